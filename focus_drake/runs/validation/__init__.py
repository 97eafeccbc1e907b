"""The offline validation of the adaptation methods (paper Sec. V-A, Fig. 3 and Fig. 7).

Question: fine-tuned from the same pre-trained model on the same target data, which method has
the lowest one-step prediction error on D_ST, the transitions where source and target dynamics
agree? D_ST is measured on a held-out validation set of free-space transitions
(``contact == False``) from target trajectories not used for training.

Steps of :func:`run_validation` (everything goes into one run folder):

1. datasets: the given folders, or collected with ``focus_drake.runs.collect.collect_dataset`` into
   ``<run>/data/{source,target_train,target_validation}`` (scenarios ``source_rope`` and
   ``target_rope`` by default);
2. the pre-trained model: the given checkpoint, or pre-trained on the source data
   (``<run>/source_model.pt``, with a by-trajectory validation split and loss curves);
3. for every seed and every method (``focus``, ``all_data``, ``low_initial_error``): fine-tune a
   copy of the pre-trained model (the seed sets the mini-batch order), then the error
   ``domain.distance`` of every validation transition;
4. statistics: per method the mean error with a 95% bootstrap CI (resampling seeds and
   validation transitions), and paired Wilcoxon signed-rank tests of FOCUS against each baseline
   on the per-transition errors (pairs = same transition, same seed), plus the same test on the
   per-seed means;
5. ``config.json``, ``results.json``, ``report.txt``, ``errors.npz`` (the error matrices),
   ``histories.json`` (every epoch record) and figures: ``fig3_validation_error.png``,
   ``fig7_weights.png`` (weight histograms per epoch and the fraction of training transitions
   below gamma per epoch), ``validation_error_per_epoch.png``.

The per-epoch validation error is recorded for the curves only: nothing is selected or tuned on
the validation set (every method trains for the configured epochs and the last model counts).
``focus-drake validate --config <run>/config.json`` re-runs a run from its config.

The package, one concept a module (import each name from its module; this file holds none):
``config`` (ValidationConfig, small_config), ``data`` (the datasets and the validation set),
``run`` (run_validation), ``report`` (report.txt), ``figures`` (the figures). The statistics
(bootstrap CI, paired Wilcoxon tests) are :mod:`focus_drake.runs.stats`' with the online ones.
"""
