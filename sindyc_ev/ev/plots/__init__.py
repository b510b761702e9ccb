"""The EV application's figures: the plan (thesis Figs. 38–44, `plan`), the closed loop against it
(Figs. 45–48, zoomed windows, energy per controller, energy audit: `closed_loop`) and the EPA validation."""
