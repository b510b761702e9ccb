"""The EV application's figures: the plan (thesis Figs. 38–44) and the EPA validation."""
