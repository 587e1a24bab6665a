"""The plant-independent safety supervisor: every limit and timeout, one piece of code for the
simulated plant and the rig."""
