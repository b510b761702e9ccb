"""The electric-vehicle application, built on the toolkit.

The thesis's three EV models and their physics (:mod:`.models`, :mod:`.physics`), the
vehicle's parameters and roles (:mod:`.params`, :mod:`.roles`), drive cycles and roads
(:mod:`.cycles`, :mod:`.road`), the thesis's model tests (:mod:`.model_tests`), the
economic cost and the full-trip planner (:mod:`.economic`, :mod:`.planner`), the
dynamic-programming reference (:mod:`.dp_reference`), the EPA validation (:mod:`.epa`),
the energy audit (:mod:`.energy`), tube-robust margins and Monte Carlo campaigns
(:mod:`.robust`, :mod:`.campaign`) and the whole study with its report (:mod:`.study`,
:mod:`.report`).

Nothing in the toolkit imports this package (an import-linter contract in
``pyproject.toml`` holds it); it registers its systems and controllers into the
toolkit's registries through the ``sindyc_ev.plugins`` entry point.
"""
