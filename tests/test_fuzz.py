"""Fuzzing the loader and the command line with random and mutated files and arrays.

Every outcome must be a valid result or one of the documented errors (docs/errors.md):
``sdlcs check`` exits 0, 1 (only for the Lemma IV.1 precheck) or 2, with a one-line
message and no traceback; the loader returns a Problem or raises an ``SdlcsError``.
Nothing may crash or hang (each example has a deadline).

The number of examples per test is 1000 (the ``sdlcs-fuzz`` profile); set the environment
variable ``SDLCS_FUZZ_EXAMPLES`` to change it.  The examples are the same on every run (CI
is reproducible); set ``SDLCS_FUZZ_RANDOM=1`` to explore new ones.
"""

from __future__ import annotations

import contextlib
import copy
import io
import json
import math
import os
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

import sdlcs  # noqa: E402
from sdlcs.cli import main  # noqa: E402
from sdlcs.errors import InfeasibleTaskError, SdlcsError  # noqa: E402
from sdlcs.io.files import loads  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = sorted((ROOT / "examples").glob("*.toml"))
TEXTS = [f.read_text() for f in EXAMPLES]
RAWS = [tomllib.loads(t) for t in TEXTS]

N_EXAMPLES = int(os.environ.get("SDLCS_FUZZ_EXAMPLES", "1000"))
settings.register_profile("sdlcs-fuzz", max_examples=N_EXAMPLES, deadline=5000, database=None,
                          derandomize=not os.environ.get("SDLCS_FUZZ_RANDOM"),
                          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                                 HealthCheck.filter_too_much], print_blob=True)
FUZZ = settings.get_profile("sdlcs-fuzz")


@pytest.fixture(scope="module", autouse=True)
def _one_parser():
    """Build the argparse parser once (8 ms each time); main() is otherwise unchanged."""
    import functools

    import sdlcs.cli

    mp = pytest.MonkeyPatch()
    mp.setattr(sdlcs.cli, "make_parser", functools.lru_cache(maxsize=1)(sdlcs.cli.make_parser))
    yield
    mp.undo()


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    d = tmp_path_factory.mktemp("fuzz")
    np.save(d / "A.npy", np.eye(2))
    (d / "W.csv").write_text("1e-8,0\n0,1e-8\n")
    return d


# ----------------------------------------------------------------------------- TOML writer

def _key(k: str) -> str:
    return k if k and all(c.isalnum() or c in "_-" for c in k) and k.isascii() else json.dumps(k)


def _val(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_val(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_key(k)} = {_val(x)}" for k, x in v.items()) + "}"
    return json.dumps(str(v))


def to_toml(d: dict[str, Any], prefix: str = "") -> str:
    """A small TOML writer: tables and arrays of tables as headers, everything else inline."""
    head, tail = [], []
    for k, v in d.items():
        name = f"{prefix}.{_key(k)}" if prefix else _key(k)
        if isinstance(v, dict) and v and all(isinstance(x, (dict, list, str, int, float, bool)) for x in v.values()):
            tail.append(f"\n[{name}]\n" + to_toml(v, name))
        elif isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
            for x in v:
                tail.append(f"\n[[{name}]]\n" + to_toml(x, name))
        else:
            head.append(f"{_key(k)} = {_val(v)}")
    return "\n".join(head) + "".join(tail) + "\n"


def test_writer_round_trips_the_examples():
    for raw in RAWS:
        assert tomllib.loads(to_toml(raw)) == raw


# ------------------------------------------------------------------------------ strategies

SPECIAL_FLOATS = [0.0, -0.0, 1.0, -1.0, 1e-320, 1e-12, 0.5, 0.7, 2.0, 1e100, 1e101, 1e308, -1e308, math.inf,
                  -math.inf, math.nan]
EXPRESSIONS = ["1/0", "2**2000", "10**10**10", "sqrt(-1)", "(-8)**(1/3)", "N", "Delta/(4N)", "Delta", "-Delta",
               "__import__('os')", "().__class__", "lambda: 1", "1e5N", "x1", "A.npy", "W.csv", "missing.npy",
               "../x.csv", "(" * 120 + "1" + ")" * 120, "-" * 250 + "1", "1" * 400, "m*g", "pi", "inf", "nan",
               "0..N", "N-1..0", "all", "1..N, 0", "0, 0", "", " ", "max()", "log(0)", "exp(1000)", "F[1,1]",
               "F[9,9]", "h[wall]", "C[x1, lambda1]", "position", "velocity", "x0", "x99", "ü", "\x00", "1 2"]
KEYS = ["A", "B", "C", "D", "E", "F", "g", "h", "Ac", "Bc", "Cc", "gc", "dt", "W", "V", "std_F", "std_h", "std_C",
        "std_Cc", "shared", "N", "x0", "Q", "R", "Sigma0", "delta", "eps", "M", "lambda_u", "lambda_wc", "u_min",
        "u_max", "psi_model", "comp_share", "constraints", "row", "a", "le", "ge", "b", "steps", "share", "name",
        "states", "inputs", "contacts", "file", "diag", "key", "format", "parameters", "system", "task",
        "reproduce", "uncertainty", "deltas", "paper_rates", "epsilon", "Delta", "sytem", "k", "m"]

floats = st.one_of(st.sampled_from(SPECIAL_FLOATS), st.floats(allow_nan=True, allow_infinity=True),
                   st.floats(-10, 10))
ints = st.one_of(st.integers(-3, 30), st.sampled_from([0, 1, 999, 1000, 1001, 10 ** 6, -(2 ** 63), 2 ** 63 - 1]))
scalars = st.one_of(floats, ints, st.booleans(), st.sampled_from(EXPRESSIONS), st.text(max_size=12))
keys = st.one_of(st.sampled_from(KEYS), st.text(min_size=1, max_size=8))


def matrices(draw_shape: bool = True):
    """Lists of numbers or of rows, sometimes ragged, sometimes with expressions."""
    row = st.lists(st.one_of(floats, ints, st.sampled_from(EXPRESSIONS[:12])), min_size=0, max_size=4)
    return st.one_of(row, st.lists(row, min_size=0, max_size=4),
                     st.builds(lambda n, m, v: [[v] * m for _ in range(n)], st.integers(0, 4), st.integers(0, 4),
                               floats))


values = st.recursive(st.one_of(scalars, matrices()),
                      lambda kids: st.one_of(st.lists(kids, max_size=4), st.dictionaries(keys, kids, max_size=3)),
                      max_leaves=10)


def _paths(node: Any, prefix: tuple = ()) -> list[tuple]:
    out = [prefix] if prefix else []
    if isinstance(node, dict):
        for k, v in node.items():
            out += _paths(v, prefix + (k,))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            out += _paths(v, prefix + (i,))
    return out


def _get(node: Any, path: tuple) -> Any:
    for p in path:
        node = node[p]
    return node


@st.composite
def mutated_raw(draw) -> dict[str, Any]:
    """An example file, parsed, with 1-3 structural mutations."""
    raw = copy.deepcopy(draw(st.sampled_from(RAWS)))
    for _ in range(draw(st.integers(1, 3))):
        paths = _paths(raw)
        if not paths:
            break
        path = draw(st.sampled_from(paths))
        parent = _get(raw, path[:-1])
        key = path[-1]
        op = draw(st.sampled_from(["set", "set", "set", "delete", "add", "rename", "grow", "shrink", "scale"]))
        if op == "set":
            parent[key] = draw(values)
        elif op == "delete":
            del parent[key]
        elif op == "add" and isinstance(parent, dict):
            parent[draw(keys)] = draw(values)
        elif op == "rename" and isinstance(parent, dict) and isinstance(key, str):
            v = parent.pop(key)
            new = draw(st.one_of(st.sampled_from(KEYS), st.just(key[:-1] or "x"), st.just(key + "s"),
                                 st.just(key.upper())))
            parent[new] = v
        elif op == "grow" and isinstance(parent[key], list):
            parent[key] = parent[key] + [draw(st.one_of(scalars, matrices()))]
        elif op == "shrink" and isinstance(parent[key], list) and parent[key]:
            parent[key] = parent[key][:-1]
        elif op == "scale" and isinstance(parent[key], (int, float)) and not isinstance(parent[key], bool):
            parent[key] = parent[key] * draw(st.sampled_from([-1, 0, 1e-3, 10, 1e6, 1e200]))
    return raw


@st.composite
def mutated_text(draw) -> bytes:
    """An example file with text-level damage: truncation, lost lines, stray characters, bad bytes."""
    text = draw(st.sampled_from(TEXTS))
    lines = text.splitlines(keepends=True)
    op = draw(st.sampled_from(["truncate", "drop-line", "dup-line", "insert", "delete-char", "bytes"]))
    if op == "truncate":
        text = text[: draw(st.integers(0, len(text)))]
    elif op == "drop-line":
        i = draw(st.integers(0, len(lines) - 1))
        text = "".join(lines[:i] + lines[i + 1:])
    elif op == "dup-line":
        i = draw(st.integers(0, len(lines) - 1))
        text = "".join(lines[: i + 1] + lines[i:])
    elif op == "insert":
        i = draw(st.integers(0, len(text)))
        text = text[:i] + draw(st.sampled_from(["[", "]", "=", '"', "\n", "#", "{", ",", "\\", "[[task]]\n",
                                                "x = 1\n", "\x00"])) + text[i:]
    elif op == "delete-char":
        i = draw(st.integers(0, max(len(text) - 1, 0)))
        text = text[:i] + text[i + 1:]
    data = text.encode("utf-8")
    if op == "bytes":
        i = draw(st.integers(0, len(data)))
        data = data[:i] + draw(st.binary(min_size=1, max_size=8)) + data[i:]
    return data


def check_outcome(path: Path) -> int:
    """Run ``sdlcs check``; the outcome must be 0, 1 (precheck) or 2, with one clean line."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(["check", str(path)])
    msg = err.getvalue().strip()
    assert code in (0, 1, 2), (code, msg)
    assert "Traceback" not in msg and "Traceback" not in out.getvalue()
    if code == 0:
        assert ": OK" in out.getvalue()
    else:
        assert msg.startswith("sdlcs: error: ") and "\n" not in msg, msg
    if code == 1:
        assert "precheck (Lemma IV.1)" in msg, msg
    return code


# ----------------------------------------------------------------------------------- tests

@FUZZ
@given(raw=mutated_raw())
def test_fuzz_mutated_files_through_check(workdir, raw):
    f = workdir / "mutated.toml"
    f.write_text(to_toml(raw), encoding="utf-8")
    check_outcome(f)


@FUZZ
@given(data=mutated_text())
def test_fuzz_damaged_text_through_check(workdir, data):
    f = workdir / "damaged.toml"
    f.write_bytes(data)
    check_outcome(f)


@st.composite
def random_system(draw) -> dict[str, Any]:
    """A random small SDLCS and task; each array right-shaped or off by one, any values.

    Hypothesis draws a seed and a few choices; numpy fills the arrays (much faster than
    drawing every entry, and just as random for this purpose).
    """
    rng = np.random.default_rng(draw(st.integers(0, 2 ** 32 - 1)))
    p_bad = draw(st.sampled_from([0.0, 0.0, 0.0, 0.02, 0.2]))   # how often an entry is special
    p_off = draw(st.sampled_from([0.0, 0.0, 0.0, 0.05, 0.3]))   # how often a shape is off by one
    nx, nu, nc = (int(v) for v in rng.integers(1, [4, 3, 4]))

    def dim(n: int) -> int:
        return n if rng.random() >= p_off else max(n + int(rng.choice([-1, 1])), 0)

    def fill(shape: tuple[int, ...]) -> np.ndarray:
        a = np.array(rng.normal(size=shape) * 10.0 ** rng.integers(-3, 2), dtype=float)
        bad = np.asarray(rng.random(shape) < p_bad)
        a[bad] = rng.choice(SPECIAL_FLOATS, size=int(bad.sum()))
        return a

    def arr(r: int, c: int | None = None) -> list:
        return fill((dim(r),) if c is None else (dim(r), dim(c))).tolist()

    def psd(n: int) -> list:
        L = rng.normal(size=(n, n)) * 1e-2
        M = L @ L.T
        kind = rng.integers(20)
        return (M if kind < 18 else M - 1e-3 * np.eye(n) if kind == 18 else fill((dim(n), dim(n)))).tolist()

    system = {"A": arr(nx, nx), "B": arr(nx, nu), "C": arr(nx, nc), "D": arr(nc, nx), "F": arr(nc, nc),
              "h": arr(nc), "uncertainty": {"W": psd(nx), "std_h": np.abs(fill((dim(nc),))).tolist()}}
    if rng.random() < 0.2:
        system["uncertainty"]["std_F"] = np.abs(np.array(arr(nc, nc))).tolist() if rng.random() < 0.9 else arr(nc, nc)
    if rng.random() < 0.5:
        system["states"] = [f"s{i}" for i in range(dim(nx))]
    N = int(rng.integers(1, 5))

    def pick(good, *bad):  # mostly a good value, sometimes a bad one
        return good if rng.random() < 0.9 or not bad else bad[int(rng.integers(len(bad)))]

    task = {"N": N, "x0": arr(nx), "R": psd(nu), "Q": psd(nx), "delta": pick(0.1, 0.5, 0.7, 0.0),
            "eps": pick(float(rng.choice([1e-3, 1e-2, 0.1])), 0.0, -1e-3), "M": pick(100.0, 1.0),
            "lambda_u": pick(10.0, -1.0, 0.0), "psi_model": str(rng.choice(["state", "param", "full"])),
            "u_min": pick(float(rng.choice([-1.0, -math.inf])), math.nan, 2.0),
            "u_max": pick(float(rng.choice([1.0, math.inf])), -math.inf)}
    if rng.random() < 0.5:
        task["constraints"] = [{"a": arr(nx), "le": float(fill(())),
                                "steps": pick(["0..N", "N", "1..N-1", [0, N]][int(rng.integers(4))], "0..N+1", "")}]
    return {"system": system, "task": task}


@FUZZ
@given(raw=random_system())
def test_fuzz_random_arrays_through_loader_and_check(workdir, raw):
    text = to_toml(raw)
    try:
        prob = loads(text)
    except SdlcsError as exc:
        assert str(exc) and "\n" not in str(exc)
    else:
        assert isinstance(prob.system, sdlcs.SDLCS) and isinstance(prob.task, sdlcs.Task)
    f = workdir / "random.toml"
    f.write_text(text, encoding="utf-8")
    check_outcome(f)


SET_KEYS = ["W", "V", "std_F", "std_h", "std_C", "A", "B", "x0", "N", "Q", "R", "delta", "eps", "M", "lambda_u",
            "lambda_wc", "u_min", "u_max", "psi_model", "comp_share", "Sigma0", "k", "m", "p_wall", "b", "name",
            "state_names", "steps", "kk", "x"]
json_values = st.recursive(st.one_of(st.none(), st.booleans(), st.integers(-5, 5), st.floats(-3, 3),
                                     st.sampled_from([1e308, -1e308, 0.0, 1e-12]), st.text(max_size=6)),
                           lambda kids: st.one_of(st.lists(kids, max_size=3),
                                                  st.dictionaries(st.text(max_size=3), kids, max_size=2)),
                           max_leaves=6)


@settings(FUZZ, max_examples=max(N_EXAMPLES // 4, 50))
@given(key=st.sampled_from(SET_KEYS), value=st.one_of(json_values.map(json.dumps), st.text(max_size=10)))
def test_fuzz_set_overrides_through_check(key, value):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(["check", str(ROOT / "examples" / "block_wall.toml"), "--set", f"{key}={value}"])
    msg = err.getvalue().strip()
    assert code in (0, 1, 2) and "Traceback" not in msg
    if code:
        assert msg.startswith("sdlcs: error: ") and "\n" not in msg, msg
    if code == 1:
        assert "precheck (Lemma IV.1)" in msg


@FUZZ
@given(text=st.text(max_size=60), names=st.dictionaries(st.sampled_from(["N", "m", "k", "Delta"]),
                                                         st.floats(allow_nan=False), max_size=4))
def test_fuzz_expressions(text, names):
    from sdlcs.io.files import FileFormatError, evaluate_expression

    try:
        v = evaluate_expression(text, names)
    except FileFormatError as exc:
        assert "\n" not in str(exc)
    else:
        assert isinstance(v, float) and not math.isnan(v)


def test_a_precheck_failure_is_the_only_exit_1(workdir):
    """Sanity check of the oracle: a known precheck failure gives 1, a known typo 2, a good file 0."""
    text = TEXTS[[f.name for f in EXAMPLES].index("cartpole.toml")]
    f = workdir / "oracle.toml"
    f.write_text(text.replace('psi_model = "param"', 'psi_model = "full"').replace("lambda_wc = 1.0 ",
                                                                                 "lambda_wc = 100.0 "))
    assert check_outcome(f) == 1
    with pytest.raises(InfeasibleTaskError):
        sdlcs.load_preset(f) and sdlcs.solve(*(lambda p: (p.system, p.task))(sdlcs.load(f)))
    f.write_text(text.replace("eps =", "epsilon ="))
    assert check_outcome(f) == 2
    f.write_text(text)
    assert check_outcome(f) == 0
