"""
Safe parsing of numbers written as arithmetic expressions in scenario files.

Scenario files may write an angle as ``pi/8`` or a frequency as ``0.05*pi``.
:func:`parse_number` evaluates such strings by walking their Python syntax
tree, so that only numeric literals, the name ``pi``, the binary operators
``+ - * / **``, unary signs and parentheses are accepted; names, calls,
attributes, subscripts and everything else are rejected without evaluation.
"""

import ast
import math
import numbers
import operator

from flexarm_ros.core.params import ParameterError
from flexarm_ros.core.yamlsafe import excerpt

__all__ = [
    'MAX_EXPRESSION_LENGTH',
    'ScenarioError',
    'parse_number',
]

#: Longest expression string accepted, a guard against pathological input.
MAX_EXPRESSION_LENGTH = 200

_NAMES = {'pi': math.pi}
_BINARY = {
    ast.Add: operator.add,
    ast.Sub: operator.sub,
    ast.Mult: operator.mul,
    ast.Div: operator.truediv,
    ast.Pow: operator.pow,
}
_UNARY = {
    ast.USub: operator.neg,
    ast.UAdd: operator.pos,
}


class ScenarioError(ParameterError):
    """
    A scenario file or a scenario value is invalid.

    Parameters
    ----------
    message : str
        The full message; it starts with the key path of the offending value.
    key : str, optional
        The key path alone, e.g. ``'events[1].force'``; kept as :attr:`key`.
    source : str, optional
        Where the scenario came from (a file path); kept as :attr:`source`.

    """

    def __init__(self, message, key=None, source=None):
        """Keep the key path and the source next to the message."""
        super().__init__(message)
        self.key = key
        self.source = source


class _Reject(Exception):
    """Internal: the expression contains a construct that is not allowed."""


def _evaluate(node):
    """Evaluate an allowed expression node as a float, raise ``_Reject`` otherwise."""
    if isinstance(node, ast.Expression):
        return _evaluate(node.body)
    if isinstance(node, ast.Constant):
        value = node.value
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise _Reject()
        return float(value)
    if isinstance(node, ast.Name):
        if node.id not in _NAMES:
            raise _Reject()
        return _NAMES[node.id]
    if isinstance(node, ast.BinOp) and type(node.op) in _BINARY:
        left = _evaluate(node.left)
        right = _evaluate(node.right)
        result = _BINARY[type(node.op)](left, right)
        if isinstance(result, complex):
            raise _Reject()
        return float(result)
    if isinstance(node, ast.UnaryOp) and type(node.op) in _UNARY:
        return _UNARY[type(node.op)](_evaluate(node.operand))
    raise _Reject()


def parse_number(value, key):
    """
    Turn a number or an arithmetic expression string into a finite float.

    Parameters
    ----------
    value : int, float or str
        A real number (``bool`` is rejected), or a string such as ``'pi/8'``,
        ``'-pi/8'``, ``'0.05*pi'`` or ``'1e-3'``: numeric literals, ``pi``,
        ``+ - * / **``, unary ``-``/``+`` and parentheses.
    key : str
        Key path of the value, used to start error messages, e.g.
        ``'initial_state[2]'``.

    Returns
    -------
    float
        The value; always finite.

    Raises
    ------
    ScenarioError
        If the value is of another type, the string is not an allowed
        expression, its evaluation fails (division by zero, overflow) or the
        result is not finite.

    """
    if isinstance(value, str):
        text = value.strip()
        if not text or len(text) > MAX_EXPRESSION_LENGTH:
            raise ScenarioError(f'{key}: cannot parse {excerpt(value)} as a number', key)
        try:
            result = _evaluate(ast.parse(text, mode='eval'))
        except (_Reject, SyntaxError, ValueError, TypeError, RecursionError, MemoryError):
            raise ScenarioError(f'{key}: cannot parse {excerpt(value)} as a number',
                                key) from None
        except (ZeroDivisionError, OverflowError) as exc:
            raise ScenarioError(
                f'{key}: cannot evaluate {excerpt(value)}: {exc}', key) from None
    elif isinstance(value, numbers.Real) and not isinstance(value, bool) \
            and type(value).__name__ != 'bool_':
        try:
            result = float(value)
        except OverflowError:
            result = math.inf
    else:
        raise ScenarioError(f'{key}: expected a number, got {excerpt(value)}', key)
    if not math.isfinite(result):
        raise ScenarioError(f'{key}: must be finite, got {result!r}', key)
    return result
