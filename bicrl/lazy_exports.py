"""A package's names imported when first used (PEP 562), so that importing the package stays light."""

from __future__ import annotations

import importlib

__all__ = ["lazy_exports"]


def lazy_exports(package: str, module_of: dict, namespace: dict, exported: list):
    """``(__getattr__, __dir__)`` for a package whose names live in its submodules.

    Parameters
    ----------
    package : str
        The package's ``__name__``.
    module_of : dict
        Exported name -> the submodule (relative name) that defines it.
    namespace : dict
        The package's ``globals()``: a name is stored there once imported.
    exported : list of str
        The package's ``__all__``.
    """

    def attribute(name: str):
        if name not in module_of:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(f"{package}.{module_of[name]}"), name)
        namespace[name] = value  # imported once
        return value

    def names():
        return sorted(set(namespace) | set(exported))

    return attribute, names
