"""Running untrusted reward code: parse, check against a whitelist, rewrite, run with a time limit.

Generated code is untrusted. `compile_reward(code, fields)` refuses, with the rule it broke, any code
outside this whitelist, and returns a `SandboxedReward` whose calls are time-limited:

Allowed
  - top level: function definitions (no decorators), assignments of constants, a docstring
  - statements: assignment (also augmented and annotated), return, if / for / while / break /
    continue / pass, expression statements
  - expressions: numbers, short strings, True/False/None; arithmetic (+ - * / // % ** @, unary
    - + not ~, & | ^ on booleans/arrays), comparisons, and/or, conditional expressions, tuples,
    lists, dicts, sets, list/set/dict comprehensions and generator expressions, lambda, subscripts
    and slices, calls
  - names: the function's own variables, `state`, `np` / `numpy` and `math` (restricted stand-ins
    holding only the whitelisted functions in NUMPY_FUNCTIONS / MATH_FUNCTIONS), and the builtins in
    SAFE_BUILTINS (abs, min, max, float, int, bool, len, sum, round, range, zip, enumerate, ...)
  - attributes: only those names: the state's fields, np/math functions, a few read-only array and
    container methods (ARRAY_ATTRIBUTES); never one starting with '_'; never assigned to
Refused (rule names in brackets)
  - import / from-import [no imports]; any name or attribute starting with '_' [no underscore
    names] (so no `__import__`, `__class__`, `__bases__`, `__globals__`, ...); exec, eval, compile,
    open, input, print, getattr/setattr/delattr, globals/locals/vars/dir, type, breakpoint, ...
    [no code execution, I/O or reflection]; try/with/raise/class/global/nonlocal/yield/await/
    del/assert/f-strings [statement not allowed]; other attributes [attribute not allowed]

Time and size limits (at run time, one-line errors naming the rule)
  - every call (and the module body) runs under a `sys.settrace` tracer that checks a wall-clock
    deadline on every traced line, call and loop iteration; past it, it raises inside the code,
    which cannot catch it (no try). An infinite `while True` stops at the deadline. The tracer
    counts Python-level work only, so the C-level work a line can start is bounded too: `range` is
    capped at MAX_ITEMS items, `**` and `*` go through a guard that refuses huge integer powers and
    sequence repetitions, list arguments to np.* functions are capped at MAX_ITEMS numbers in all,
    `sum` takes numeric starts only (no quadratic list concatenation), and no numpy function that
    allocates by a size argument (zeros, ones, arange, ...) is offered.
This is an in-process sandbox against the mistakes and stray constructs of generated code, with
every escape route we know of closed; it is not an OS boundary (run the scorer in its own
process, e.g. the reward service's actor, for code from an endpoint you do not trust at all).
The trace hook is per thread and restored after the call (CPython 3.11; a debugger's or coverage
tool's own tracer is put back).
"""

from __future__ import annotations

import ast
import math
import operator
import sys
import time
import types
from collections.abc import Iterable

import numpy as np

from tadpol.errors import TadpolError

ENTRY_POINT = "compute_dense_reward"
MAX_ITEMS = 100_000             # range() length, sequence repetition, list/tuple arguments to np.*
MAX_INT_BITS = 100_000          # integer results of ** and * beyond this are refused
MAX_STRING = 200                # string constants (dict keys, labels)

NUMPY_FUNCTIONS = (
    "abs", "absolute", "sqrt", "square", "exp", "expm1", "log", "log1p", "log2", "log10", "tanh", "sinh", "cosh",
    "sin", "cos", "tan", "arcsin", "arccos", "arctan", "arctan2", "hypot", "deg2rad", "rad2deg", "degrees", "radians",
    "clip", "minimum", "maximum", "fmin", "fmax", "sum", "mean", "median", "max", "min", "amax", "amin", "std", "var",
    "prod", "cumsum", "diff", "dot", "inner", "cross", "sign", "floor", "ceil", "round", "mod", "fmod", "power",
    "where", "any", "all", "argmax", "argmin", "isfinite", "isnan", "isinf", "nan_to_num", "array", "asarray",
    "concatenate", "stack", "zeros_like", "ones_like", "float64", "float32", "exp2", "sinc", "heaviside",
    "logical_and", "logical_or", "logical_not", "average", "count_nonzero", "interp",
)
NUMPY_CONSTANTS = ("pi", "e", "inf", "nan")
LINALG_FUNCTIONS = ("norm",)
MATH_FUNCTIONS = (
    "sqrt", "exp", "expm1", "log", "log1p", "log2", "log10", "tanh", "sinh", "cosh", "sin", "cos", "tan", "asin",
    "acos", "atan", "atan2", "hypot", "fabs", "floor", "ceil", "trunc", "copysign", "fmod", "degrees", "radians",
    "isfinite", "isnan", "isinf", "pow", "erf", "erfc", "fsum",
)
MATH_CONSTANTS = ("pi", "e", "tau", "inf", "nan")
ARRAY_ATTRIBUTES = (
    "sum", "mean", "max", "min", "std", "var", "prod", "any", "all", "argmax", "argmin", "clip", "dot", "item",
    "tolist", "copy", "flatten", "ravel", "reshape", "shape", "size", "ndim", "T", "cumsum",
    "get", "items", "keys", "values", "append", "linalg",
)
FORBIDDEN_NAMES = {
    "exec": "code execution", "eval": "code execution", "compile": "code execution", "__import__": "imports",
    "open": "I/O", "input": "I/O", "print": "I/O", "breakpoint": "I/O", "help": "I/O", "exit": "I/O", "quit": "I/O",
    "getattr": "reflection", "setattr": "reflection", "delattr": "reflection", "hasattr": "reflection",
    "globals": "reflection", "locals": "reflection", "vars": "reflection", "dir": "reflection",
    "type": "reflection", "object": "reflection", "super": "reflection", "classmethod": "reflection",
    "staticmethod": "reflection", "property": "reflection", "memoryview": "reflection", "id": "reflection",
    "callable": "reflection", "issubclass": "reflection",
    "os": "I/O", "sys": "reflection", "subprocess": "I/O", "builtins": "reflection", "importlib": "imports",
}

_STATEMENTS = (ast.FunctionDef, ast.Return, ast.Assign, ast.AugAssign, ast.AnnAssign, ast.Expr, ast.If, ast.For,
               ast.While, ast.Break, ast.Continue, ast.Pass)
_EXPRESSIONS = (ast.BoolOp, ast.BinOp, ast.UnaryOp, ast.Compare, ast.IfExp, ast.Call, ast.Constant, ast.Name,
                ast.Attribute, ast.Subscript, ast.Slice, ast.Tuple, ast.List, ast.Dict, ast.Set, ast.ListComp,
                ast.SetComp, ast.DictComp, ast.GeneratorExp, ast.Lambda, ast.Starred)
_OTHER = (ast.Module, ast.arguments, ast.arg, ast.keyword, ast.comprehension, ast.Load, ast.Store,
          ast.And, ast.Or, ast.Add, ast.Sub, ast.Mult, ast.Div, ast.FloorDiv, ast.Mod, ast.Pow, ast.MatMult,
          ast.BitAnd, ast.BitOr, ast.BitXor, ast.USub, ast.UAdd, ast.Not, ast.Invert,
          ast.Eq, ast.NotEq, ast.Lt, ast.LtE, ast.Gt, ast.GtE, ast.In, ast.NotIn, ast.Is, ast.IsNot)
_ALLOWED = _STATEMENTS + _EXPRESSIONS + _OTHER
_GUARDED_OPS = {ast.Pow: "pow", ast.Mult: "mul", ast.Mod: "mod"}


class SandboxError(TadpolError):
    """Reward code refused (a rule broken) or failed while running (one line, with the rule)."""


def _refuse(rule: str, node: ast.AST | None, detail: str) -> SandboxError:
    where = f"line {node.lineno}: " if node is not None and hasattr(node, "lineno") else ""
    return SandboxError(f"reward code refused (rule: {rule}): {where}{detail}")


def _strip_annotations(tree: ast.Module) -> None:
    """Annotations are documentation here: dropped before checking (`-> float`, `x: np.ndarray`)."""
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.Lambda)):
            args = node.args
            for a in args.posonlyargs + args.args + args.kwonlyargs + [args.vararg, args.kwarg]:
                if a is not None:
                    a.annotation = None
            if isinstance(node, ast.FunctionDef):
                node.returns = None
    for parent in ast.walk(tree):
        for field in ("body", "orelse"):
            body = getattr(parent, field, None)
            if isinstance(body, list):
                for i, stmt in enumerate(body):
                    if isinstance(stmt, ast.AnnAssign):
                        body[i] = (ast.copy_location(ast.Assign(targets=[stmt.target], value=stmt.value), stmt)
                                   if stmt.value is not None else ast.copy_location(ast.Pass(), stmt))


def check(tree: ast.Module, attributes: Iterable[str]) -> None:
    """Raise SandboxError for the first rule the tree breaks."""
    allowed_attrs = set(attributes) | set(NUMPY_FUNCTIONS) | set(NUMPY_CONSTANTS) | set(LINALG_FUNCTIONS) \
        | set(MATH_FUNCTIONS) | set(MATH_CONSTANTS) | set(ARRAY_ATTRIBUTES)
    for stmt in tree.body:
        if isinstance(stmt, ast.Expr) and isinstance(stmt.value, ast.Constant):
            continue  # docstring
        if not isinstance(stmt, (ast.FunctionDef, ast.Assign)):
            if isinstance(stmt, (ast.Import, ast.ImportFrom)):
                names = ", ".join(a.name for a in stmt.names)
                raise _refuse("no imports", stmt, f"import of {names} (np and math are provided; import nothing)")
            raise _refuse("top level", stmt, f"{type(stmt).__name__} at top level; only function "
                          "definitions and constant assignments are allowed there")
    entry = [s for s in tree.body if isinstance(s, ast.FunctionDef) and s.name == ENTRY_POINT]
    if not entry:
        raise _refuse("entry point", None, f"no top-level function `{ENTRY_POINT}(state)`")
    if len(entry[0].args.args) + len(entry[0].args.posonlyargs) < 1:
        raise _refuse("entry point", entry[0], f"`{ENTRY_POINT}` must take the state as its argument")
    # Every violation is collected; the gravest is reported (imports, then underscore names, then
    # code execution / I/O / reflection, then the rest), the first in the source among equals.
    found: list[tuple[int, int, SandboxError]] = []

    def refuse(priority, rule, node, detail):
        found.append((priority, getattr(node, "lineno", 0), _refuse(rule, node, detail)))

    for node in ast.walk(tree):
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            refuse(0, "no imports", node, f"import of {', '.join(a.name for a in node.names)}")
        elif isinstance(node, ast.Name):
            if node.id.startswith("_"):
                refuse(1, "no underscore names", node, f"name {node.id!r}")
            elif node.id in FORBIDDEN_NAMES:
                refuse(2, f"no {FORBIDDEN_NAMES[node.id]}", node, f"{node.id!r} is not allowed")
        elif isinstance(node, ast.Attribute):
            if node.attr.startswith("_"):
                refuse(1, "no underscore names", node, f"attribute {node.attr!r}")
            elif not isinstance(node.ctx, ast.Load):
                refuse(3, "read-only attributes", node, f"assigning attribute {node.attr!r}")
            elif node.attr not in allowed_attrs:
                refuse(3, "attribute not allowed", node, f"attribute {node.attr!r} (allowed: the state's "
                       "fields, np./math. functions, a few array methods)")
        elif isinstance(node, (ast.FunctionDef, ast.Lambda, ast.arg)):
            name = getattr(node, "name", None) or getattr(node, "arg", None)
            if name and name.startswith("_"):
                refuse(1, "no underscore names", node, f"name {name!r}")
            if isinstance(node, ast.FunctionDef) and node.decorator_list:
                refuse(3, "statement not allowed", node, "decorators")
        elif isinstance(node, ast.keyword) and node.arg and node.arg.startswith("_"):
            refuse(1, "no underscore names", node, f"keyword {node.arg!r}")
        elif isinstance(node, ast.Constant):
            if isinstance(node.value, (bytes, complex)) or node.value is Ellipsis:
                refuse(3, "constant not allowed", node, f"{type(node.value).__name__} constant")
            elif isinstance(node.value, str) and len(node.value) > MAX_STRING and not _is_docstring(tree, node):
                refuse(3, "constant not allowed", node, f"string constant longer than {MAX_STRING}")
        if not isinstance(node, _ALLOWED) and not isinstance(node, (ast.Import, ast.ImportFrom)):
            refuse(3, "statement not allowed", node, f"{type(node).__name__} is not allowed")
    if found:
        raise min(found, key=lambda f: (f[0], f[1]))[2]


def _is_docstring(tree: ast.Module, node: ast.Constant) -> bool:
    for owner in [tree] + [n for n in ast.walk(tree) if isinstance(n, ast.FunctionDef)]:
        first = owner.body[0] if owner.body else None
        if isinstance(first, ast.Expr) and first.value is node:
            return True
    return False


class _Guard(ast.NodeTransformer):
    """`a ** b`, `a * b`, `a % b` (also augmented) -> `__sb_binop('pow', a, b)`; `range` -> the capped one."""

    def visit_BinOp(self, node):
        self.generic_visit(node)
        kind = _GUARDED_OPS.get(type(node.op))
        if kind is None:
            return node
        return ast.copy_location(ast.Call(ast.Name("__sb_binop", ast.Load()),
                                          [ast.Constant(kind), node.left, node.right], []), node)

    def visit_AugAssign(self, node):
        self.generic_visit(node)
        kind = _GUARDED_OPS.get(type(node.op))
        if kind is None:
            return node
        load = _as_load(node.target)
        call = ast.Call(ast.Name("__sb_binop", ast.Load()), [ast.Constant(kind), load, node.value], [])
        return ast.copy_location(ast.Assign(targets=[node.target], value=call), node)


def _as_load(target: ast.expr) -> ast.expr:
    copy = ast.parse(ast.unparse(target), mode="eval").body
    return copy


def _binop(kind: str, a, b):
    if kind == "pow":
        if _is_int(a) and _is_int(b) and b > 0 and abs(a) > 1 and b * max(1, int(abs(a)).bit_length()) > MAX_INT_BITS:
            raise SandboxError(f"reward code stopped (rule: size limit): integer power {a} ** {b} is too large")
        return operator.pow(a, b)
    if kind == "mul":
        for seq, n in ((a, b), (b, a)):
            if isinstance(seq, (str, list, tuple)) and _is_int(n) and len(seq) * n > MAX_ITEMS:
                raise SandboxError(f"reward code stopped (rule: size limit): sequence repeated {n} times")
        if _is_int(a) and _is_int(b) and int(a).bit_length() + int(b).bit_length() > MAX_INT_BITS:
            raise SandboxError("reward code stopped (rule: size limit): integer product too large")
        return operator.mul(a, b)
    if isinstance(a, str):
        raise SandboxError("reward code stopped (rule: no string formatting): '%' on a string")
    return operator.mod(a, b)


def _is_int(x) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def _range(*args):
    r = range(*args)
    if len(r) > MAX_ITEMS:
        raise SandboxError(f"reward code stopped (rule: size limit): range of {len(r)} items (at most {MAX_ITEMS})")
    return r


def _weight(x, memo: dict, cap: int) -> int:
    """Elements in nested lists/tuples (shared sublists counted each time they appear), capped."""
    if not isinstance(x, (list, tuple)):
        return 1
    key = id(x)
    if key in memo:
        return memo[key]
    memo[key] = cap + 1  # a list containing itself is "too big"
    total = 0
    for item in x:
        total += _weight(item, memo, cap)
        if total > cap:
            break
    memo[key] = min(total, cap + 1)
    return memo[key]


def _sized(fn):
    """fn with its list/tuple arguments limited to MAX_ITEMS elements in all (numpy converts them in C)."""
    def call(*args, **kwargs):
        memo: dict = {}
        for a in (*args, *kwargs.values()):
            if isinstance(a, (list, tuple)) and _weight(a, memo, MAX_ITEMS) > MAX_ITEMS:
                raise SandboxError(f"reward code stopped (rule: size limit): a list of more than {MAX_ITEMS} "
                                   f"numbers passed to {getattr(fn, '__name__', 'a function')}")
        return fn(*args, **kwargs)
    call.__name__ = getattr(fn, "__name__", "function")
    return call


def _sum(iterable, start=0):
    if not isinstance(start, (int, float, np.number)):
        raise SandboxError("reward code stopped (rule: size limit): sum() with a non-numeric start")
    return sum(iterable, start)


def _namespace(module, names, constants=()) -> types.SimpleNamespace:
    values = {n: _sized(getattr(module, n)) for n in names if hasattr(module, n)}
    values.update({n: getattr(module, n) for n in constants if hasattr(module, n)})
    return types.SimpleNamespace(**values)


NP = _namespace(np, NUMPY_FUNCTIONS, NUMPY_CONSTANTS)
NP.linalg = _namespace(np.linalg, LINALG_FUNCTIONS)
MATH = _namespace(math, MATH_FUNCTIONS, MATH_CONSTANTS)
SAFE_BUILTINS = {
    "abs": abs, "min": min, "max": max, "float": float, "int": int, "bool": bool, "len": len, "sum": _sum,
    "round": round, "range": _range, "zip": zip, "enumerate": enumerate, "list": list, "tuple": tuple,
    "dict": dict, "set": set, "any": any, "all": all, "sorted": sorted, "reversed": reversed, "map": map,
    "filter": filter, "divmod": divmod, "isinstance": isinstance,
}


class _Deadline(BaseException):
    """Raised by the tracer inside the sandboxed code (BaseException: nothing there catches it)."""


class SandboxedReward:
    """A checked reward function: `reward(state) -> float`, each call time-limited."""

    def __init__(self, code: str, attributes: Iterable[str] = (), time_limit_s: float = 0.25,
                 filename: str = "<reward code>"):
        self.code = code
        self.time_limit_s = float(time_limit_s)
        self.filename = filename
        try:
            tree = ast.parse(code, filename=filename)
        except SyntaxError as e:
            raise SandboxError(f"reward code refused (rule: syntax): line {e.lineno}: {e.msg}") from None
        _strip_annotations(tree)
        check(tree, attributes)
        tree = ast.fix_missing_locations(_Guard().visit(tree))
        program = compile(tree, filename, "exec")
        self._globals = {"__builtins__": dict(SAFE_BUILTINS), "np": NP, "numpy": NP, "math": MATH,
                         "__sb_binop": _binop, "range": _range, "__name__": "reward_code"}
        self._run(lambda: exec(program, self._globals), "while defining the functions")
        self._entry = self._globals[ENTRY_POINT]

    def __call__(self, state) -> float:
        value = self._run(lambda: self._entry(state), "")
        # Text2Reward's own format returns (reward, {component: value}); take the reward.
        if isinstance(value, (tuple, list)) and len(value) == 2 and isinstance(value[1], dict):
            value = value[0]
        try:
            out = float(value)
        except (TypeError, ValueError):
            raise SandboxError(f"reward code returned {type(value).__name__}, not a number") from None
        if not math.isfinite(out):
            raise SandboxError(f"reward code returned {out}, not a finite number")
        return out

    def _run(self, fn, when: str):
        deadline = time.perf_counter() + self.time_limit_s

        def tracer(frame, event, arg):
            if time.perf_counter() > deadline:
                raise _Deadline
            return tracer

        previous = sys.gettrace()
        sys.settrace(tracer)
        try:
            return fn()
        except _Deadline:
            raise SandboxError(f"reward code stopped (rule: time limit): ran past {self.time_limit_s:g} s"
                               + (f" {when}" if when else "")) from None
        except SandboxError:
            raise
        except RecursionError:
            raise SandboxError("reward code failed: recursion too deep") from None
        except Exception as e:  # noqa: BLE001 - the code's own error, in one line
            line = _code_line(e, self.filename)
            message = str(e).splitlines()[0][:200] if str(e) else ""
            raise SandboxError(f"reward code failed{line}: {type(e).__name__}: {message}") from None
        finally:
            sys.settrace(previous)


def _code_line(error: BaseException, filename: str) -> str:
    tb, line = error.__traceback__, None
    while tb is not None:
        if tb.tb_frame.f_code.co_filename == filename:
            line = tb.tb_lineno
        tb = tb.tb_next
    return f" at line {line}" if line else ""


def compile_reward(code: str, attributes: Iterable[str] = (), time_limit_s: float = 0.25,
                   filename: str = "<reward code>") -> SandboxedReward:
    """Check and load reward code; SandboxError (naming the rule) if it breaks one."""
    return SandboxedReward(code, attributes, time_limit_s, filename)


class State:
    """The read-only state object the function receives: `state.torso_height`, `state.action`, ..."""

    __slots__ = ("_values",)

    def __init__(self, values: dict):
        object.__setattr__(self, "_values", dict(values))

    def __getattr__(self, name):
        try:
            return object.__getattribute__(self, "_values")[name]
        except KeyError:
            raise AttributeError(f"the state has no field {name!r}") from None

    def __setattr__(self, name, value):
        raise AttributeError("the state is read-only")

    def __getitem__(self, name):  # state["torso_height"] works too
        return self.__getattr__(name)
