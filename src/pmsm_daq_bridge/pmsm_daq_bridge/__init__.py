"""Plant side of the loop: simulated PMSM drive and the NI USB-6008 bridge to a SEW
MOVIDRIVE drive; nodes sim_plant and daq_bridge."""
