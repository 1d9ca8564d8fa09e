"""Position controllers of one cylinder: PID, SMC and ASMC (paper sec. 3 and 4.1)."""
