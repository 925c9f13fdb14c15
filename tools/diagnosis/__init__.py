"""Validation and diagnosis of measured runs: the plant replay (:mod:`.replay`, its cache
:mod:`.replay_cache`), the study's metrics, validation (:mod:`.validation`), residual signatures
and accounting, the diagnosis itself (:mod:`.engine`), its passes and outputs (:mod:`.passes`)
and the hidden-effect study (:mod:`.hidden_effects`)."""
