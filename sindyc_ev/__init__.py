"""sindyc-ev: SINDyC system identification and model predictive control.

Any controlled ODE through one protocol (:class:`System`), SINDyC surrogates
identified with pysindy, NMPC and QP-MPC on true or learned models; the
thesis's electric vehicle (a full-trip IPOPT planner and receding-horizon
energy management) is the flagship application.
"""

__version__ = "0.1.0"

from sindyc_ev import smath as math  # noqa: E402,F401  (sindyc_ev.smath: numpy/CasADi functions)
from sindyc_ev.errors import SindycEvError  # noqa: E402
from sindyc_ev.system import Layout, System  # noqa: E402

__all__ = ["System", "Layout", "SindycEvError", "math", "__version__"]
