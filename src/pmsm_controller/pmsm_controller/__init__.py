"""Discrete PID, fuzzy self-tuner and FSTOPID speed control law; node fstpid_controller."""
