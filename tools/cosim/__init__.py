"""Co-simulation in virtual time: the closed loop (:mod:`.engine`), scenarios (:mod:`.scenario`,
``scenarios/``), fault kinds (:mod:`.faults`), the navigation node, the regression suite
(:mod:`.regress`, ``golden/``), the figures of a run (:mod:`.ramp`, :mod:`.run_metrics`), the
paper's demo (:mod:`.demo`) and field-like runs of the paper's test (:mod:`.field_runs`)."""
