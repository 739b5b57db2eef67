"""Arithmetic expressions between named parameters, evaluated without ``eval``.

A model file may write ``mass = "fmass"`` or ``stiffness = "0.5*(2*pi*f_u)**2*m_uim"``.
The text is parsed by Python's ``ast`` module and walked here; only numbers, names,
the arithmetic operators and a fixed list of math functions are accepted, so a model
file can never run code.
"""

from __future__ import annotations

import ast
import math
from collections.abc import Mapping
from functools import lru_cache

from ..errors import ModelError
from ..limits import CHAIN

FUNCTIONS = {
    "sqrt": math.sqrt, "sin": math.sin, "cos": math.cos, "tan": math.tan,
    "asin": math.asin, "acos": math.acos, "atan": math.atan, "atan2": math.atan2,
    "exp": math.exp, "log": math.log, "log10": math.log10, "abs": abs,
    "min": min, "max": max, "hypot": math.hypot,
    "radians": math.radians, "degrees": math.degrees,
}
CONSTANTS = {"pi": math.pi, "e": math.e}
MAX_LENGTH = 1000      # characters: a model's expressions are short; a long one is a mistake
MAX_DEPTH = 50         # nesting of operations and calls

_BINARY = {
    ast.Add: lambda a, b: a + b, ast.Sub: lambda a, b: a - b,
    ast.Mult: lambda a, b: a * b, ast.Div: lambda a, b: a / b,
    ast.Pow: lambda a, b: a ** b, ast.Mod: lambda a, b: a % b,
}
_UNARY = {ast.USub: lambda a: -a, ast.UAdd: lambda a: a}


@lru_cache(maxsize=4096)
def parse(text: str) -> ast.Expression:
    """Parse and check an expression once; rebuilding a model re-uses the tree.
    What an expression may cost is bounded: its length, its nesting, and (numbers
    being floats) the size of a power."""
    if len(text) > MAX_LENGTH:
        raise ModelError(f"expression of {len(text)} characters '{text[:40]}...'",
                         expected=f"at most {MAX_LENGTH} characters")
    try:
        tree = ast.parse(text.strip(), mode="eval")
    except SyntaxError as exc:
        raise ModelError(f"cannot parse expression '{text}': {exc.msg}",
                         expected="an arithmetic expression of numbers and parameter names") from None
    except (RecursionError, MemoryError):
        raise ModelError(f"expression '{text[:40]}...' is nested too deeply",
                         expected=f"at most {MAX_DEPTH} levels") from None
    if _depth(tree) > MAX_DEPTH:
        raise ModelError(f"expression '{text[:40]}...' is nested more than {MAX_DEPTH} levels deep")
    for node in ast.walk(tree):
        allowed = (ast.Expression, ast.BinOp, ast.UnaryOp, ast.Constant, ast.Name, ast.Load,
                   ast.Call, *_BINARY, *_UNARY)
        if not isinstance(node, allowed):
            raise ModelError(f"expression '{text}' uses {type(node).__name__}, which is not allowed",
                             expected="numbers, parameter names, + - * / ** %, and "
                                      + ", ".join(sorted(FUNCTIONS)))
        if isinstance(node, ast.Constant) and not isinstance(node.value, (int, float)):
            raise ModelError(f"expression '{text}' contains the non-numeric constant {node.value!r}")
        if isinstance(node, ast.Call):
            if not isinstance(node.func, ast.Name) or node.func.id not in FUNCTIONS or node.keywords:
                raise ModelError(f"expression '{text}' calls something that is not an allowed function",
                                 expected=", ".join(sorted(FUNCTIONS)))
    return tree


def _depth(node: ast.AST) -> int:
    depth, level = 0, [node]
    while level:                      # breadth first: no recursion on a deep tree
        depth += 1
        level = [child for n in level for child in ast.iter_child_nodes(n)]
    return depth


@lru_cache(maxsize=4096)
def names(text: str) -> frozenset[str]:
    """The parameter names an expression refers to (functions and constants excluded)."""
    tree = parse(text)
    called = {n.func.id for n in ast.walk(tree) if isinstance(n, ast.Call)}
    return frozenset({n.id for n in ast.walk(tree) if isinstance(n, ast.Name)} - called - set(CONSTANTS))


def rename(text: str, mapping: Mapping[str, str]) -> str:
    """The expression with its parameter names replaced by ``mapping`` (others kept),
    e.g. to give a mounted model's parameters their prefix."""
    tree = parse(text)
    called = {n.func.id for n in ast.walk(tree) if isinstance(n, ast.Call)}
    if not (names(text) & set(mapping)):
        return text

    class Renamer(ast.NodeTransformer):
        def visit_Name(self, node: ast.Name) -> ast.Name:
            if node.id in mapping and node.id not in called:
                return ast.copy_location(ast.Name(id=mapping[node.id], ctx=node.ctx), node)
            return node

    return ast.unparse(Renamer().visit(ast.parse(text.strip(), mode="eval")))


def evaluate(text: str, scope: Mapping[str, float]) -> float:
    """Value of an expression, with parameter values taken from ``scope``."""

    def walk(node: ast.AST) -> float:
        if isinstance(node, ast.Expression):
            return walk(node.body)
        if isinstance(node, ast.Constant):
            return float(node.value)      # floats throughout: 10**10**10 overflows at once
        if isinstance(node, ast.Name):
            if node.id in scope:
                return scope[node.id]
            if node.id in CONSTANTS:
                return CONSTANTS[node.id]
            raise ModelError(f"expression '{text}' names unknown parameter '{node.id}'",
                             expected="a name defined under [parameters]")
        if isinstance(node, ast.BinOp):
            return _BINARY[type(node.op)](walk(node.left), walk(node.right))
        if isinstance(node, ast.UnaryOp):
            return _UNARY[type(node.op)](walk(node.operand))
        if isinstance(node, ast.Call):
            return FUNCTIONS[node.func.id](*(walk(a) for a in node.args))
        raise AssertionError("parse() admitted a node it should have refused")

    try:
        value = float(walk(parse(text)))
    except (ZeroDivisionError, ValueError, OverflowError, TypeError) as exc:
        if isinstance(exc, ModelError):
            raise
        raise ModelError(f"expression '{text}' cannot be evaluated: {exc}") from None
    if not math.isfinite(value):
        raise ModelError(f"expression '{text}' is {value}", expected="a finite number")
    return value


def _number(raw) -> float:
    """A number written in a model file, as a finite float."""
    try:
        value = float(raw)
    except (OverflowError, TypeError, ValueError) as exc:
        raise ModelError(f"{str(raw)[:40]!r} is not a usable number: {exc}", expected="a finite number") from None
    if not math.isfinite(value):
        raise ModelError(f"{value} is not finite", expected="a finite number")
    return value


def evaluate_parameters(parameters: Mapping[str, float | str]) -> dict[str, float]:
    """Values of all parameters, each may refer to others (in any order, no cycles).

    Raises ModelError with ``key='parameters.NAME'`` for an unknown name or a cycle.
    """
    values: dict[str, float] = {}
    visiting: list[str] = []

    def value_of(name: str) -> float:
        if name in values:
            return values[name]
        if name in visiting:
            cycle = " -> ".join(visiting[visiting.index(name):] + [name])
            raise ModelError(f"parameters refer to each other in a cycle: {cycle}",
                             key=f"parameters.{name}")
        raw = parameters[name]
        if len(visiting) >= CHAIN:
            raise ModelError(f"parameters refer to parameters more than {CHAIN} deep "
                             f"({' -> '.join(visiting[:3])} -> ...) (idworkbench.limits.CHAIN)",
                             key=f"parameters.{visiting[0]}", expected="shorter chains of parameters")
        visiting.append(name)
        try:
            if isinstance(raw, str):
                for dep in names(raw):
                    if dep not in parameters:
                        raise ModelError(f"expression '{raw}' names unknown parameter '{dep}'",
                                         expected="a name defined under [parameters]")
                    value_of(dep)
                values[name] = evaluate(raw, values)
            else:
                values[name] = _number(raw)
        except ModelError as exc:
            raise exc.located(key=f"parameters.{name}") from None
        finally:
            visiting.pop()
        return values[name]

    for name in parameters:
        value_of(name)
    return values
