"""Feature expressions: a small safe grammar, evaluated with numpy and CasADi, stored as text.

A feature such as ``sqrt(h1_v)``, ``h1_v*u_v`` or ``exp(-x/2)`` is parsed by a hand-written
recursive-descent parser (no ``eval``: the text of a command line or a surrogate file never runs
code) into a tree of :class:`Expr` nodes over named variables. The grammar::

    expr    := term (("+" | "-") term)*
    term    := unary (("*" | "/") unary)*
    unary   := ("-" | "+") unary | power
    power   := atom (("^" | "**") unary)?          (right-associative)
    atom    := NUMBER | NAME | NAME "(" expr ("," expr)* ")" | "(" expr ")"

``NAME`` is a state or input of the library; the functions are those of :mod:`sindyc_ev.smath`
(:data:`FUNCTIONS`: ``sin cos tan exp log tanh sinh cosh sqrt fabs abs arctan`` of one argument,
``arctan2 fmax fmin`` of two, and the smooth guards ``smooth_sqrt(x, width)``,
``smooth_abs(x, width)``). A tree evaluates through :mod:`sindyc_ev.smath`, so the numpy value
and the CasADi expression (what NMPC differentiates and LTV-QP linearises) are one formula, and
:meth:`Expr.text` writes it back in the same grammar (the surrogate file's form).

A feature written as a Python function of the variables with :mod:`sindyc_ev.smath`
(``lambda v: sm.smooth_sqrt(v["h1_v"], 0.01)``) is traced once with CasADi symbols and its graph
translated into the same tree (:func:`from_function`); a function that uses anything CasADi
cannot trace (numpy, a Python ``if`` on a value) is refused with the reason.

Examples
--------
>>> import numpy as np
>>> e = parse("sqrt(h1_v)*u_v - exp(-h1_v/2)")
>>> e.text()
'(sqrt(h1_v) * u_v) - exp((-h1_v) / 2)'
>>> sorted(e.variables())
['h1_v', 'u_v']
>>> round(float(e.evaluate({"h1_v": np.float64(4.0), "u_v": np.float64(1.5)})), 6)
2.864665
>>> parse("h1_v +* 2")
Traceback (most recent call last):
...
sindyc_ev.identification.expressions.ExpressionError: feature 'h1_v +* 2': unexpected '*' at character 7
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

from sindyc_ev import smath as sm
from sindyc_ev.errors import UsageError

__all__ = ["Expr", "ExpressionError", "FUNCTIONS", "parse", "parse_list", "from_function", "MAX_LENGTH"]

#: Longest feature text accepted (a feature is a formula, not a program).
MAX_LENGTH = 400
#: Deepest nesting accepted (the parser recurses).
MAX_DEPTH = 40


class ExpressionError(UsageError):
    """A feature expression that cannot be parsed or used; the message names the offending token
    (``reason``: the message without the expression's text)."""

    reason: str = ""


#: Functions of the grammar: name -> (number of arguments, smath function).
FUNCTIONS = {
    "sin": (1, sm.sin),
    "cos": (1, sm.cos),
    "tan": (1, sm.tan),
    "exp": (1, sm.exp),
    "log": (1, sm.log),
    "tanh": (1, sm.tanh),
    "sinh": (1, sm.sinh),
    "cosh": (1, sm.cosh),
    "sqrt": (1, sm.sqrt),
    "fabs": (1, sm.fabs),
    "abs": (1, sm.fabs),
    "arctan": (1, sm.arctan),
    "arctan2": (2, sm.arctan2),
    "fmax": (2, sm.fmax),
    "fmin": (2, sm.fmin),
    "smooth_sqrt": (2, sm.smooth_sqrt),
    "smooth_abs": (2, sm.smooth_abs),
}
#: Functions whose second argument is a width: a positive number, not an expression of variables.
_WIDTH_ARG = ("smooth_sqrt", "smooth_abs")

_TOKEN = re.compile(
    r"\s*(?:(?P<num>(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?)|(?P<name>[A-Za-z_][A-Za-z0-9_]*)|(?P<op>\*\*|[-+*/^(),]))"
)


# -- the tree ---------------------------------------------------------------------------------------
class Expr:
    """A node of a feature expression (immutable)."""

    def evaluate(self, env):
        """Value with ``env[name]`` for each variable: numpy arrays or CasADi symbols (via smath)."""
        raise NotImplementedError

    def text(self) -> str:
        """The expression in the grammar of :func:`parse` (fully parenthesised; parses back to itself)."""
        raise NotImplementedError

    def variables(self) -> set:
        raise NotImplementedError

    def __str__(self) -> str:
        return self.text()


@dataclass(frozen=True)
class Num(Expr):
    value: float

    def evaluate(self, env):
        return self.value

    def text(self) -> str:
        return repr(float(self.value)) if not float(self.value).is_integer() else str(int(self.value))

    def variables(self) -> set:
        return set()


@dataclass(frozen=True)
class Var(Expr):
    name: str

    def evaluate(self, env):
        return env[self.name]

    def text(self) -> str:
        return self.name

    def variables(self) -> set:
        return {self.name}


@dataclass(frozen=True)
class Neg(Expr):
    arg: Expr

    def evaluate(self, env):
        return -self.arg.evaluate(env)

    def text(self) -> str:
        return f"-{_wrap(self.arg)}"

    def variables(self) -> set:
        return self.arg.variables()


_BINARY = {
    "+": lambda a, b: a + b,
    "-": lambda a, b: a - b,
    "*": lambda a, b: a * b,
    "/": lambda a, b: a / b,
    "^": lambda a, b: a**b,
}


@dataclass(frozen=True)
class Bin(Expr):
    op: str
    left: Expr
    right: Expr

    def evaluate(self, env):
        return _BINARY[self.op](self.left.evaluate(env), self.right.evaluate(env))

    def text(self) -> str:
        return f"{_wrap(self.left)} {self.op} {_wrap(self.right)}"

    def variables(self) -> set:
        return self.left.variables() | self.right.variables()


@dataclass(frozen=True)
class Call(Expr):
    name: str
    args: tuple

    def evaluate(self, env):
        fn = FUNCTIONS[self.name][1]
        values = [a.evaluate(env) for a in self.args]
        if self.name in _WIDTH_ARG:
            values[1] = float(values[1])
        return fn(*values)

    def text(self) -> str:
        return f"{self.name}({', '.join(a.text() for a in self.args)})"

    def variables(self) -> set:
        out: set = set()
        for a in self.args:
            out |= a.variables()
        return out


def _wrap(e: Expr) -> str:
    if isinstance(e, (Num, Var, Call)) and not (isinstance(e, Num) and e.value < 0):
        return e.text()
    return f"({e.text()})"


# -- the parser -------------------------------------------------------------------------------------
class _Parser:
    def __init__(self, text: str, label: str):
        self.text, self.label = text, label
        self.tokens = self._tokenise()
        self.i = 0
        self.depth = 0

    def fail(self, what: str, pos: int | None = None):
        where = f" at character {pos + 1}" if pos is not None else ""
        exc = ExpressionError(f"{self.label} {self.text!r}: {what}{where}")
        exc.reason = f"{what}{where}"
        raise exc

    def _tokenise(self):
        tokens, pos = [], 0
        text = self.text
        while pos < len(text):
            if text[pos:].strip() == "":
                break
            m = _TOKEN.match(text, pos)
            if m is None or m.end() == pos:
                bad = text[pos:].lstrip()[:1]
                self.fail(f"unexpected {bad!r}", len(text) - len(text[pos:].lstrip()))
            assert m is not None
            kind = m.lastgroup
            assert kind is not None
            tokens.append((kind, m.group(kind), m.start(kind)))
            pos = m.end()
        tokens.append(("end", "", len(text)))
        return tokens

    def peek(self):
        return self.tokens[self.i]

    def take(self, value=None):
        tok = self.tokens[self.i]
        if value is not None and tok[1] != value:
            shown = "the end" if tok[0] == "end" else repr(tok[1])
            self.fail(f"expected {value!r}, found {shown}", tok[2])
        self.i += 1
        return tok

    def parse(self) -> Expr:
        if not self.tokens[:-1]:
            self.fail("empty feature")
        e = self.expr()
        tok = self.peek()
        if tok[0] != "end":
            self.fail(f"unexpected {tok[1]!r}", tok[2])
        return e

    def _nest(self):
        self.depth += 1
        if self.depth > MAX_DEPTH:
            self.fail(f"nested deeper than {MAX_DEPTH} levels")

    def expr(self) -> Expr:
        self._nest()
        e = self.term()
        while self.peek()[1] in ("+", "-") and self.peek()[0] == "op":
            op = self.take()[1]
            e = Bin(op, e, self.term())
        self.depth -= 1
        return e

    def term(self) -> Expr:
        e = self.unary()
        while self.peek()[1] in ("*", "/") and self.peek()[0] == "op":
            op = self.take()[1]
            e = Bin(op, e, self.unary())
        return e

    def unary(self) -> Expr:
        tok = self.peek()
        if tok[0] == "op" and tok[1] in ("-", "+"):
            self.take()
            self._nest()
            arg = self.unary()
            self.depth -= 1
            if tok[1] == "+":
                return arg
            return Num(-arg.value) if isinstance(arg, Num) else Neg(arg)
        return self.power()

    def power(self) -> Expr:
        base = self.atom()
        if self.peek()[0] == "op" and self.peek()[1] in ("^", "**"):
            self.take()
            self._nest()
            exponent = self.unary()
            self.depth -= 1
            return Bin("^", base, exponent)
        return base

    def atom(self) -> Expr:
        kind, value, pos = self.take()
        if kind == "num":
            number = float(value)
            if not math.isfinite(number):
                self.fail(f"number {value!r} is not finite", pos)
            return Num(number)
        if kind == "name":
            if self.peek()[1] == "(" and self.peek()[0] == "op":
                if value not in FUNCTIONS:
                    self.fail(
                        f"unknown function {value!r} (the functions are {', '.join(sorted(FUNCTIONS))})",
                        pos,
                    )
                self.take("(")
                args = [self.expr()]
                while self.peek()[1] == ",":
                    self.take()
                    args.append(self.expr())
                self.take(")")
                n = FUNCTIONS[value][0]
                if len(args) != n:
                    self.fail(f"{value} takes {n} argument(s), got {len(args)}", pos)
                if value in _WIDTH_ARG and not (isinstance(args[1], Num) and args[1].value > 0):
                    self.fail(f"the width of {value} must be a number > 0 (in the unit of its argument)", pos)
                return Call(value, tuple(args))
            if value in FUNCTIONS:
                self.fail(f"function {value!r} needs its argument(s) in parentheses", pos)
            return Var(value)
        if kind == "op" and value == "(":
            e = self.expr()
            self.take(")")
            return e
        self.fail("unexpected end of the feature" if kind == "end" else f"unexpected {value!r}", pos)
        raise AssertionError  # (fail raises)


def parse(text: str, names=None, *, label: str = "feature") -> Expr:
    """The tree of ``text``; with ``names``, every variable must be one of them.

    Raises
    ------
    ExpressionError
        (a :class:`~sindyc_ev.errors.UsageError`, exit code 2) naming the offending token.
    """
    if not isinstance(text, str):
        raise ExpressionError(f"{label} must be a text such as 'sqrt(h1_v)', got {type(text).__name__}")
    if len(text) > MAX_LENGTH:
        raise ExpressionError(f"{label} {text[:40]!r}…: longer than {MAX_LENGTH} characters")
    e = _Parser(text, label).parse()
    if names is not None:
        check_names(e, names, text, label=label)
    return e


def check_names(e: Expr, names, text: str | None = None, *, label: str = "feature") -> None:
    """Refuse a variable of ``e`` that is not in ``names``."""
    unknown = sorted(e.variables() - set(names))
    if unknown:
        reason = f"unknown name {unknown[0]!r}; the variables are {', '.join(names)}"
        exc = ExpressionError(f"{label} {text or e.text()!r}: {reason}")
        exc.reason = reason
        raise exc


def parse_list(text: str, names=None, *, label: str = "--features") -> list[tuple[str, Expr]]:
    """``"sqrt(h1_v), h1_v*u_v"`` as ``[(text, tree), ...]``: split at commas outside parentheses."""
    if not isinstance(text, str) or not text.strip():
        raise ExpressionError(f"{label}: give a comma-separated list of features, e.g. 'sqrt(h1_v),h1_v*u_v'")
    parts, depth, start = [], 0, 0
    for i, ch in enumerate(text):
        if ch == "(":
            depth += 1
        elif ch == ")":
            depth -= 1
        elif ch == "," and depth == 0:
            parts.append(text[start:i])
            start = i + 1
    parts.append(text[start:])
    out = []
    for part in parts:
        part = part.strip()
        if not part:
            raise ExpressionError(f"{label} {text!r}: an empty feature between commas")
        out.append((part, parse(part, names, label=f"{label} feature")))
    return out


# -- tracing a function written with smath ----------------------------------------------------------
def from_function(fn, names, *, label: str = "feature") -> Expr:
    """The tree of ``fn(v)``, ``v`` a mapping name -> value, written with :mod:`sindyc_ev.smath`.

    ``fn`` is called once with CasADi symbols; its graph is translated node by node. Raises
    :class:`ExpressionError` with the reason when it cannot be (an unknown name, numpy on a symbol,
    a comparison, an operation the grammar does not have).
    """
    import warnings

    import casadi as ca

    symbols = {n: ca.SX.sym(n) for n in names}
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FutureWarning)  # numpy on a symbol: CasADi's legacy notice
            out = fn(_Names(symbols, label))
    except ExpressionError:
        raise
    except Exception as exc:  # noqa: BLE001 - any failure of the user's function is the reason
        raise ExpressionError(
            f"{label}: calling it with CasADi symbols failed ({type(exc).__name__}: {str(exc)[:160]}); write "
            "it with sindyc_ev.smath (sm.exp, sm.smooth_sqrt, ...) and no Python `if` on a value"
        ) from None
    try:
        out = ca.SX(out)
    except Exception:  # noqa: BLE001
        raise ExpressionError(f"{label}: it returned {type(out).__name__}, not one expression") from None
    if out.shape != (1, 1):
        raise ExpressionError(f"{label}: it must return one value, got shape {out.shape}")
    if ca.depends_on(out, ca.vertcat(*symbols.values())) is False or out.is_constant():
        raise ExpressionError(
            f"{label}: its value does not depend on any variable (a constant, or the function turned a symbol "
            "into a number with float(), math.* or numpy); write it with sindyc_ev.smath"
        )
    by_name = {str(s): n for n, s in symbols.items()}
    return _from_sx(out[0, 0], by_name, label, {})


class _Names(dict):
    def __init__(self, symbols, label):
        super().__init__(symbols)
        self.label = label

    def __missing__(self, key):
        raise ExpressionError(f"{self.label}: unknown name {key!r}; the variables are {', '.join(self)}")


def _ops():
    import casadi as ca

    unary = {
        ca.OP_EXP: "exp",
        ca.OP_LOG: "log",
        ca.OP_SQRT: "sqrt",
        ca.OP_SIN: "sin",
        ca.OP_COS: "cos",
        ca.OP_TAN: "tan",
        ca.OP_ATAN: "arctan",
        ca.OP_TANH: "tanh",
        ca.OP_SINH: "sinh",
        ca.OP_COSH: "cosh",
        ca.OP_FABS: "fabs",
    }
    binary = {ca.OP_ADD: "+", ca.OP_SUB: "-", ca.OP_MUL: "*", ca.OP_DIV: "/", ca.OP_POW: "^", ca.OP_CONSTPOW: "^"}
    calls = {ca.OP_FMAX: "fmax", ca.OP_FMIN: "fmin", ca.OP_ATAN2: "arctan2"}
    return ca, unary, binary, calls


def _from_sx(x, by_name, label, memo) -> Expr:
    ca, unary, binary, calls = _ops()
    if x.is_constant():
        value = float(x)
        if not math.isfinite(value):
            raise ExpressionError(f"{label}: a constant {value} is not finite")
        return Num(value)
    if x.is_symbolic():
        return Var(by_name[x.name()])
    key = x.element_hash()
    if key in memo:
        return memo[key]
    op = x.op()
    deps = [_from_sx(x.dep(i), by_name, label, memo) for i in range(x.n_dep())]
    if op in unary:
        out: Expr = Call(unary[op], (deps[0],))
    elif op in binary:
        out = Bin(binary[op], deps[0], deps[1])
    elif op in calls:
        out = Call(calls[op], (deps[0], deps[1]))
    elif op == ca.OP_NEG:
        out = Neg(deps[0])
    elif op == ca.OP_SQ:
        out = Bin("*", deps[0], deps[0])
    elif op == ca.OP_TWICE:
        out = Bin("*", Num(2.0), deps[0])
    elif op == ca.OP_INV:
        out = Bin("/", Num(1.0), deps[0])
    else:
        raise ExpressionError(
            f"{label}: its CasADi graph has an operation sindyc-ev cannot write as a closed form "
            f"(CasADi op {op}: {str(x)[:80]}); use the functions of sindyc_ev.smath without comparisons "
            "or if_else"
        )
    memo[key] = out
    return out
