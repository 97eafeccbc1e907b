# Offline-validation defaults of the rope domain (fields of
# focus_drake.runs.validation.config.ValidationConfig) for `focus-drake validate --domain rope` (the
# default). ValidationConfig's own defaults are the rope's (source_rope / target_rope, paper
# sizes), so nothing is listed.
{}
