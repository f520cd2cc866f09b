"""Pure control math of the paper: model equations, observer (44), surface (14), law (15),
reaching law (16), H-infinity stage (41)/(42), baselines. No I/O; imports nothing of
``rig``, ``drivers`` or ``sim``."""
