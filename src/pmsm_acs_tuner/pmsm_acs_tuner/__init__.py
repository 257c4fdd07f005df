"""Batched closed-loop simulation, step metrics, costs and the Ant Colony System PID tuner;
node acs_tuner."""
