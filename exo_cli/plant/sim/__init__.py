"""The simulated plant of ``design/plant.md``: prescribed trunk motion, IMU and load cell,
CAN delay, the drive's velocity and current loops, motor, gear, pulley, Bowden cable with capstan
friction, compliance and slack, braces and soft tissue. Batched: one step advances many
parameter sets at once; a single trial is a batch of one."""
