"""Running a trial: the control loop (:mod:`.loop`), its clocks (:mod:`.clock`), the upright
tare (:mod:`.tare`) and a whole session built from a protocol (:mod:`.session`)."""
