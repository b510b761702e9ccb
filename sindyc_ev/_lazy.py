"""Package namespaces whose names resolve on first access (PEP 562).

A package ``__init__`` that re-exports its submodules' names eagerly imports
every heavy library any of them needs (pysindy, scikit-learn, scipy, CVXPY);
``sindyc-ev --help`` and ``load_surrogate`` need none of them. Written here
because the standard library has no helper for it (``importlib.util.LazyLoader``
defers whole modules, not names).
"""

from __future__ import annotations

import importlib


def lazy_namespace(package: str, sources: dict, namespace: dict):
    """``(__getattr__, __dir__, __all__)`` for ``package`` re-exporting ``{submodule: names}``.

    ``namespace`` is the package's ``globals()``; a resolved name is cached there.
    """
    where = {name: module for module, names in sources.items() for name in names}
    exported = [name for names in sources.values() for name in names]

    def resolve(name):
        module = where[name]
        target = importlib.import_module(module if module.startswith("sindyc_ev") else f"{package}.{module}")
        namespace[name] = getattr(target, name)
        return namespace[name]

    # A name equal to its submodule's (``identification.rollout``, the function) is resolved now:
    # importing the submodule later would set the package attribute to the module itself.
    for name, module in where.items():
        if name == module.rpartition(".")[2]:
            resolve(name)

    def __getattr__(name):
        if name not in where:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        return resolve(name)

    def __dir__():
        return sorted(set(namespace) | set(exported))

    return __getattr__, __dir__, exported
