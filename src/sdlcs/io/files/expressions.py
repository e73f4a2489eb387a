"""Arithmetic expressions in system files: ``"g*m_p/m_c"``, ``"Delta/(4N)"``, ``"sqrt(2)"``.

Any number of a file may be written as arithmetic of the ``[parameters]`` (and of ``N`` and
``Delta`` in ``steps`` and ``share``).  :func:`evaluate_expression` evaluates such a string
by walking its Python syntax tree, allowing numbers, names, ``+ - * / **``, parentheses and
a few functions: nothing is ever passed to ``eval``.
"""

from __future__ import annotations

import ast
import math
import operator
import re
import sys
from typing import Any, Mapping, Sequence

from sdlcs.io.files.messages import FileFormatError, suggest

__all__ = ["evaluate_expression", "MAX_EXPRESSION", "RESERVED_NAMES"]

#: Longest expression accepted in a string.
MAX_EXPRESSION = 300

_FUNCS: dict[str, Any] = {"sqrt": math.sqrt, "exp": math.exp, "log": math.log, "sin": math.sin, "cos": math.cos,
                          "tan": math.tan, "abs": abs, "min": min, "max": max}
_CONSTS = {"pi": math.pi, "inf": math.inf}
#: Names that a ``[parameters]`` entry may not take: those of steps and shares, functions and constants, and the
#: keyword ``allow_paths`` of the loaders (which take parameters as keywords too).
RESERVED_NAMES = frozenset({"N", "Delta", "delta", "Δ", "allow_paths", *_FUNCS, *_CONSTS})
_BINOPS = {ast.Add: operator.add, ast.Sub: operator.sub, ast.Mult: operator.mul, ast.Div: operator.truediv,
           ast.Pow: operator.pow}
# A number, taken whole (the atomic group stops "1e2" being read as 1 times a name e2).
_NUM = r"(?>(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?)"
_IMPLICIT_NUM = re.compile(rf"(?<![\w.])({_NUM})\s*(?=[^\W\d]|\()")
_IMPLICIT_PAREN = re.compile(r"\)\s*(?=[\w(])")


class _ExprError(Exception):
    pass


def _checked(out: float, args: Sequence[float], node: ast.AST) -> float:
    """``out``, unless finite operands overflowed to ±inf or an infinite operand vanished into a finite result."""
    if math.isinf(out) and all(math.isfinite(a) for a in args):
        raise _ExprError(f"overflows: {ast.unparse(node)} is larger than {sys.float_info.max:.3g} in size")
    if math.isfinite(out) and any(math.isinf(a) for a in args):
        raise _ExprError(f"{ast.unparse(node)} is {out:g} only because a value in it is infinite (as 1/inf is 0); an "
                         "infinite value may only give ±inf, so give a finite number")
    return out


def _ev(node: ast.AST, names: Mapping[str, float]) -> float:
    if isinstance(node, ast.Constant):
        v = node.value
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise _ExprError(f"{v!r} is not a number")
        if isinstance(v, float) and math.isinf(v):  # a literal such as 1e400
            raise _ExprError(f"a number overflows: it is larger than {sys.float_info.max:.3g} in size")
        return float(v)
    if isinstance(node, ast.Name):
        if node.id in names:
            return float(names[node.id])
        known = sorted(k for k in names if k not in _CONSTS)
        hint = suggest(node.id, known)
        raise _ExprError(f"unknown name {node.id!r}" + (hint or (f"; known names: {', '.join(known)}" if known else
                                                             "; define it in [parameters]")))
    if isinstance(node, ast.BinOp) and type(node.op) in _BINOPS:
        a, b = _ev(node.left, names), _ev(node.right, names)
        out = _BINOPS[type(node.op)](a, b)
        if isinstance(out, complex):
            raise _ExprError("the result is complex (a negative number to a fractional power)")
        return _checked(float(out), (a, b), node)
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.USub, ast.UAdd)):
        v = _ev(node.operand, names)
        return -v if isinstance(node.op, ast.USub) else v
    if (isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id in _FUNCS
            and not node.keywords):
        args = [_ev(a, names) for a in node.args]
        out = float(_FUNCS[node.func.id](*args))
        return out if node.func.id in ("min", "max") else _checked(out, args, node)
    raise _ExprError("only numbers, names, + - * / ** ( ) and " + ", ".join(_FUNCS) + " are allowed")


def evaluate_expression(text: str, names: Mapping[str, float], where: str = "expression") -> float:
    """Evaluate an arithmetic expression such as ``"g*m_p/m_c"`` or ``"Delta/(4N)"``.

    Numbers followed by a name or a parenthesis multiply (``4N`` is ``4*N``); a number in
    scientific notation is one number (``1e2`` is 100 even with a parameter named ``e2``,
    and ``2e3x`` is ``2000*x``).  Only arithmetic on numbers and the given names is allowed
    (no attribute access, no calls other than sqrt, exp, log, sin, cos, tan, abs, min, max);
    ``pi`` and ``inf`` are known.

    Raises
    ------
    FileFormatError
        If the text is not such an expression, the value is NaN or complex, a step
        overflows (finite numbers whose result is ±inf, e.g. ``10**200*10**200``, or a
        literal such as ``1e400``), or an infinite value vanishes into a finite one
        (``1/k`` with ``k = inf``).  ``inf`` itself may be written, and an infinite value
        may give ±inf (``-u_max``) or be passed through ``min``/``max``: the fields then
        refuse ±inf except where they allow it (``u_min``, ``u_max``).
    """
    text = str(text)
    if len(text) > MAX_EXPRESSION:
        raise FileFormatError(f"{where}: the expression is longer than {MAX_EXPRESSION} characters", field=where)
    src = _IMPLICIT_PAREN.sub(")*", _IMPLICIT_NUM.sub(r"\1*", text.strip()))
    scope = {**_CONSTS, **names}
    try:
        tree = ast.parse(src, mode="eval")
        val = _ev(tree.body, scope)
    except _ExprError as exc:
        raise FileFormatError(f"{where}: {text!r}: {exc}", field=where) from None
    except (SyntaxError, ValueError, TypeError, ZeroDivisionError, OverflowError, RecursionError, MemoryError) as exc:
        what = {ZeroDivisionError: "divides by zero", OverflowError: "overflows"}.get(type(exc))
        detail = what or f"is not a number or an arithmetic expression ({type(exc).__name__}: {exc})"
        raise FileFormatError(f"{where}: {text!r} {detail}".replace("\n", " "), field=where) from None
    if math.isnan(val):
        raise FileFormatError(f"{where}: {text!r} evaluates to NaN; give a number", field=where)
    return val
