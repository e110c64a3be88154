"""A training run's configuration and where it lives.

Modules: ``sections`` (the sections of a training config: data, augment, optim, eval, runtime,
each validating itself, and the field metadata that says what identifies a run),
``train_config`` (:class:`~mmil.config.train_config.TrainConfig`, its sections and policy config
nested, presets), ``migrate`` (the layouts of config files, 1 to 4, and the one versioned
migration between them), ``resolved`` (the config resolved
against its dataset), ``identity`` (what identifies a run: the fields that do not change it,
the resume check, the experiments' run hashes), ``layout`` (the run directory: every name in
it is spelled there and nowhere else).
"""
