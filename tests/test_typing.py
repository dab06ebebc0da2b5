"""Type hints on avsat's public API (``avsat/py.typed`` promises them).

Every callable reachable from ``avsat.__all__`` and from the ``__all__`` of the
annotated submodules (functions, and the ``__init__``, public methods and
properties of the classes) must have a signature that resolves with
``inspect.signature(..., eval_str=True)`` and annotations on every parameter
but self/cls/*args/**kwargs and on the return.

Names used only in annotations are imported under ``if TYPE_CHECKING:`` (no
runtime cost, no import cycles); the test executes those blocks into the
namespace the annotations are evaluated in, so they are checked too.
"""

from __future__ import annotations

import ast
import importlib
import inspect

import pytest

import avsat

# Submodules whose public names (their ``__all__``) are annotated.
ANNOTATED_MODULES = (
    "avsat.balance",
    "avsat.cyclebalance",
    "avsat.didf",
    "avsat.limitcycles",
    "avsat.loop",
    "avsat.loopview",
    "avsat.lti_stability",
    "avsat.model",
    "avsat.nonlinear",
    "avsat.orbit_record",
    "avsat.orbits",
    "avsat.parallel",
    "avsat.phasors",
    "avsat.piecewise",
    "avsat.platoon",
    "avsat.platoon_response",
    "avsat.platoon_sim",
    "avsat.platoon_string",
    "avsat.plots",
    "avsat.progress",
    "avsat.response",
    "avsat.scenarios",
    "avsat.simulate",
    "avsat.simulate_states",
    "avsat.stability",
    "avsat.steady_state",
)

def _public_objects():
    """{"module.qualname": object} of every public class and function."""
    found = {}
    namespaces = [avsat] + [importlib.import_module(m) for m in ANNOTATED_MODULES]
    for namespace in namespaces:
        for name in namespace.__all__:
            obj = getattr(namespace, name)
            if inspect.isclass(obj) or inspect.isfunction(obj):
                found[f"{obj.__module__}.{obj.__qualname__}"] = obj
    return found


def _members(cls):
    """(name, function, is_property) of the class's own public API."""
    for name, attr in vars(cls).items():
        if name.startswith("_") and name != "__init__":
            continue
        if isinstance(attr, property):
            yield name, attr.fget, True
        elif isinstance(attr, (staticmethod, classmethod)):
            yield name, attr.__func__, False
        elif inspect.isfunction(attr):
            yield name, attr, False


def _checked_callables(obj):
    """(label, function, is_property) of what a public object must annotate."""
    if inspect.isfunction(obj):
        return [(obj.__qualname__, obj, False)]
    return [
        (f"{obj.__qualname__}.{name}", function, is_property)
        for name, function, is_property in _members(obj)
    ]


def _typing_namespace(module_name):
    """The module's globals plus what its ``if TYPE_CHECKING:`` blocks import."""
    module = importlib.import_module(module_name)
    namespace = dict(vars(module))
    tree = ast.parse(inspect.getsource(module))
    for node in tree.body:
        if (
            isinstance(node, ast.If)
            and isinstance(node.test, ast.Name)
            and node.test.id == "TYPE_CHECKING"
        ):
            block = ast.Module(body=node.body, type_ignores=[])
            exec(compile(block, module.__file__, "exec"), namespace)
    return namespace


_NAMESPACES = {}


def _problems(function, is_property):
    """Why the function's hints are incomplete ([] when complete)."""
    module_name = function.__module__
    if module_name not in _NAMESPACES:
        _NAMESPACES[module_name] = _typing_namespace(module_name)
    signature = inspect.signature(
        function, eval_str=True, globals=_NAMESPACES[module_name]
    )
    problems = []
    skipped_kinds = (inspect.Parameter.VAR_POSITIONAL, inspect.Parameter.VAR_KEYWORD)
    for index, parameter in enumerate(signature.parameters.values()):
        if index == 0 and parameter.name in ("self", "cls"):
            continue
        if parameter.kind in skipped_kinds:
            continue
        if parameter.annotation is inspect.Parameter.empty:
            problems.append(f"parameter {parameter.name!r}")
    is_init = function.__name__ == "__init__"
    if signature.return_annotation is inspect.Signature.empty and not is_init:
        problems.append("return" + (" (property)" if is_property else ""))
    return problems


PUBLIC = _public_objects()
CHECKED = sorted(PUBLIC)


@pytest.mark.parametrize("qualified", CHECKED)
def test_public_names_are_fully_annotated(qualified):
    incomplete = {
        label: problems
        for label, function, is_property in _checked_callables(PUBLIC[qualified])
        if (problems := _problems(function, is_property))
    }
    assert incomplete == {}
