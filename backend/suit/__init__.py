"""The virtual suit: captured or scripted motion sent as the hardware would send it."""
