"""The input checks, in one package: each failure is one line (a
:class:`~focus_drake.errors.UserError`) naming the file, flag or field and the value found.

=============  ==============================================================================
module         what it checks
=============  ==============================================================================
fields         every typed YAML/JSON file alike: field names, types, the range rules (one rule
               table per setting, flags and config.json share them), the loaders that refuse
               a key given twice (``load_yaml``, ``load_json``)
scenarios      scenario files beyond types: readable file, known domain, bounded sizes, tasks
               inside the workspace; the typed loader of every domain's scenarios and the one
               scenario-to-YAML
inputs         values, paths, checkpoints, scenarios and the online configuration given to a
               verb or to the library (the flags' rule table)
integrity      datasets: fingerprints (scenario hash, seed) and array shapes of trajectory files
=============  ==============================================================================

The command line's checks of each verb's arguments, which know the verbs, are
:mod:`focus_drake.commands.arguments` (built on these). "Validation" is the offline adaptation
experiment's name (:mod:`focus_drake.runs.validation`), not a check's.
"""
