"""A constructor's keyword defaults, read from its module's source without importing the module.

The command line's ``--help`` lists which kernels take each option and with which default
(:mod:`bicrl.cli.options`). Those come from the kernels' constructor signatures, and
importing a kernel's module imports JAX, which ``--help`` must not wait for. So the
signature is read from the source with :mod:`ast`: each default must be a literal, or the
name of a module-level constant that is one (``temperatures=DEFAULT_TEMPERATURES``).
``tests/samplers/test_registry.py`` checks that what is read here equals what
:func:`inspect.signature` gives once the module is imported.
"""

from __future__ import annotations

import ast
import functools
import importlib.util
import pathlib

__all__ = ["keyword_defaults", "module_constant"]


@functools.cache
def _module_tree(module: str) -> ast.Module:
    # The file is found from the top-level package alone: find_spec of "bicrl.model.priors"
    # would import its parent package, and bicrl.model imports JAX.
    top, *inner = module.split(".")
    spec = importlib.util.find_spec(top)
    if spec is not None and not inner and spec.submodule_search_locations is None:  # a top-level module
        source = None if spec.loader is None else spec.loader.get_source(top)
        if source is None:
            raise ValueError(f"{module}: no source to read the signature from")
        return ast.parse(source)
    folders = [] if spec is None else list(spec.submodule_search_locations or [])
    candidates = [
        candidate
        for folder in folders
        for candidate in (
            ([pathlib.Path(folder, *inner[:-1], f"{inner[-1]}.py")] if inner else [])
            + [pathlib.Path(folder, *inner, "__init__.py")]
        )
    ]
    path = next((candidate for candidate in candidates if candidate.is_file()), None)
    if path is None:
        raise ValueError(f"{module}: no source to read the signature from")
    return ast.parse(path.read_text(encoding="utf-8"))


def _definition(tree: ast.Module, name: str, module: str) -> ast.FunctionDef | ast.ClassDef:
    for node in tree.body:
        if isinstance(node, (ast.FunctionDef, ast.ClassDef)) and node.name == name:
            return node
    raise ValueError(f"{module}: no function or class {name!r} at its top level")


def _value(node: ast.expr, tree: ast.Module, module: str):
    """A default's value: a literal, or a module constant bound to one."""
    if isinstance(node, ast.Name):
        binding = next(
            (
                statement.value
                for statement in tree.body
                if isinstance(statement, ast.Assign)
                and any(isinstance(target, ast.Name) and target.id == node.id for target in statement.targets)
            ),
            None,
        )
        node = node if binding is None else binding
    try:
        return ast.literal_eval(node)
    except ValueError:
        raise ValueError(
            f"{module}: the default {ast.unparse(node)!r} is neither a literal nor a module constant bound to one "
            "(--help reads defaults without importing the kernel)"
        ) from None


def module_constant(module: str, name: str):
    """The value of the module-level constant ``name`` of ``module`` (bound to a literal), read from the source."""
    return _value(ast.Name(id=name, ctx=ast.Load()), _module_tree(module), module)


def keyword_defaults(target: str, exclude: tuple[str, ...] = ()) -> dict:
    """The parameters with a default of ``"module:name"``, a function or a class's ``__init__``, in order.

    Parameters named in ``exclude`` are left out (their defaults are not read).

    Raises
    ------
    ValueError
        If the source is missing, ``name`` is not defined at the top of ``module`` (a class
        must define its own ``__init__``), or a default cannot be read without running code.
    """
    return dict(_keyword_defaults(target, tuple(exclude)))


@functools.cache
def _keyword_defaults(target: str, exclude: tuple[str, ...]) -> dict:
    module, name = target.split(":")
    tree = _module_tree(module)
    node = _definition(tree, name, module)
    if isinstance(node, ast.ClassDef):
        inits = [item for item in node.body if isinstance(item, ast.FunctionDef) and item.name == "__init__"]
        if not inits:
            raise ValueError(f"{target}: the class defines no __init__ of its own")
        node = inits[0]
    arguments = node.args
    positional = [*arguments.posonlyargs, *arguments.args]
    with_default = positional[len(positional) - len(arguments.defaults) :]
    pairs = list(zip(with_default, arguments.defaults, strict=True))
    # kw_defaults holds None for a keyword-only parameter without a default.
    keyword_only = zip(arguments.kwonlyargs, arguments.kw_defaults, strict=True)
    pairs += [(arg, default) for arg, default in keyword_only if default is not None]
    return {arg.arg: _value(default, tree, module) for arg, default in pairs if arg.arg not in exclude}
