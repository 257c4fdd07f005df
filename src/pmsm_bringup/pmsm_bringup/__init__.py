"""Launch files, parameters, recorder and replay nodes, bag I/O, the paper experiments, the
report and the pmsm command."""
