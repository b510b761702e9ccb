"""The EV's physics, written once for numpy and CasADi: longitudinal dynamics, battery, thermal."""
