"""Deprecated alias of :mod:`sindyc_ev.smath` (renamed so it does not shadow the standard library's ``math``).

``from sindyc_ev import math as sm`` keeps working for this release with a
:class:`DeprecationWarning`; write ``from sindyc_ev import smath as sm``.
"""

import warnings

from sindyc_ev.smath import *  # noqa: F401,F403
from sindyc_ev.smath import __all__  # noqa: F401

warnings.warn(
    "sindyc_ev.math is renamed sindyc_ev.smath; sindyc_ev.math will be removed in the next release",
    DeprecationWarning,
    stacklevel=2,
)
