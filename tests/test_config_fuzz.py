"""Fuzzing the config loader through the command line: malformed configs exit 2 with one line.

Every generated config carries one certain error (a sweep over ``experiment.seeds``, which is
never sweepable, as the last sweep key; ``_check_sweep`` runs after every section is built), so no
example can be a valid run; ``engine.run`` is replaced by a failure in case one were. Whatever
else is generated (wrong types, out-of-range values, unknown keys and sections, bad sweeps, NaN
and infinity, huge lists, unicode keys) may fail first. Empty files, directories and binary files
are generated too. Each error kind alone is tested in tests/test_config.py and tests/test_cli.py.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import json
import math
import tempfile
from pathlib import Path
from typing import Any
from unittest import mock

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from qran_jax import cli
from qran_jax.run import config as C
from qran_jax.run import engine

CERTAIN_ERROR = ("experiment.seeds", [1, 2])
FIELDS = {name: [f.name for f in dataclasses.fields(cls)]
          for name, cls in C.SECTIONS.items()}
# Values each validator rejects (out of range or not allowed), per section and field.
OUT_OF_RANGE = [
    ("experiment", "seeds", 0), ("experiment", "root_seed", -1), ("experiment", "chunk_steps", 0),
    ("experiment", "controllers", []), ("experiment", "controllers", ["pid"]),
    ("env", "dt", -0.1), ("env", "dynamics", "bullet"), ("env", "t_max", 0),
    ("env", "dropout_prob", 1.0), ("env", "fov_deg", 180.0), ("env", "tilt_range_deg", [80, 20]),
    ("env", "latency_steps", 51), ("ran", "capacity", 0), ("ran", "eta0", 1e4),
    ("ran", "basis", "cubic"), ("ran", "d_min", 0.0), ("qlearning", "gamma", 1.5),
    ("qlearning", "actions", [8.0]), ("qlearning", "actions", [1.0, 1.0]),
    ("qlearning", "prior", "pid"), ("supervised", "epochs", 0),
    ("supervised", "output_scale", 0.0), ("supervised_ran", "tau", -1.0),
    ("ran", "capacity", 2**40), ("env", "profile", "nope"),
]

scalars = st.one_of(
    st.integers(min_value=-(2**70), max_value=2**70), st.floats(allow_nan=True),
    st.booleans(), st.text(max_size=8), st.sampled_from([math.nan, math.inf, -math.inf]),
)
values = st.recursive(scalars, lambda inner: st.lists(inner, max_size=4), max_leaves=8)
keys = st.one_of(st.text(min_size=1, max_size=12), st.sampled_from(
    [f for fields in FIELDS.values() for f in fields]))


@st.composite
def sections(draw) -> dict[str, Any]:
    """A document: known sections with random, wrong or out-of-range entries, unknown ones."""
    doc: dict[str, Any] = {}
    for _ in range(draw(st.integers(0, 4))):
        known = st.sampled_from(list(C.SECTIONS))
        section = draw(st.one_of(known, known, known, st.text(min_size=1, max_size=10)))
        table = doc.setdefault(section, {})
        kind = draw(st.sampled_from(["random", "out_of_range", "non_finite", "huge_list"]))
        if kind == "random":
            table[draw(keys)] = draw(values)
        elif kind == "out_of_range":
            sec, key, bad = draw(st.sampled_from(OUT_OF_RANGE))
            doc.setdefault(sec, {})[key] = bad
        elif kind == "non_finite":
            fields = FIELDS.get(section) or ["eta0"]
            table[draw(st.sampled_from(fields))] = draw(st.sampled_from([math.nan, math.inf,
                                                                         -math.inf]))
        else:
            table[draw(keys)] = [draw(st.floats(-10, 10))] * draw(st.integers(1000, 5000))
    return doc


@st.composite
def sweeps(draw) -> dict[str, Any]:
    """A [sweep] table of random, badly shaped or valid axes, ending with the certain error."""
    table: dict[str, Any] = {}
    for _ in range(draw(st.integers(0, 3))):
        key = draw(st.one_of(
            st.sampled_from([f"{s}.{f}" for s in C.SWEEPABLE for f in FIELDS[s]]),
            st.sampled_from(["ran", "ran.", "experiment.seeds", "env.profile", ".x", "foo.bar"]),
            st.text(max_size=10)))
        table[key] = draw(st.one_of(values, st.just([]), st.lists(values, max_size=3),
                                    st.dictionaries(st.text(max_size=3), scalars, max_size=2)))
    table.pop(CERTAIN_ERROR[0], None)
    table[CERTAIN_ERROR[0]] = CERTAIN_ERROR[1]
    return table


def toml_value(v: Any) -> str:
    """``v`` in TOML syntax (NaN and infinity included)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
    if isinstance(v, int):
        return str(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, dict):
        return "{" + ", ".join(f"{toml_key(k)} = {toml_value(x)}" for k, x in v.items()) + "}"
    return "[" + ", ".join(toml_value(x) for x in v) + "]"


def toml_key(k: str) -> str:
    return json.dumps(k, ensure_ascii=False)


def to_toml(doc: dict[str, Any]) -> str:
    lines = []
    for section, table in doc.items():
        lines.append(f"[{toml_key(section)}]")
        lines += [f"{toml_key(k)} = {toml_value(v)}" for k, v in table.items()]
    return "\n".join(lines) + "\n"


@st.composite
def config_files(draw) -> tuple[str, Any]:
    """(kind, content): a TOML or JSON document with the certain error, or a broken file."""
    kind = draw(st.sampled_from(["toml"] * 6 + ["json"] * 2 + ["empty", "binary", "directory"]))
    if kind in ("toml", "json"):
        doc = draw(sections())
        doc["sweep"] = draw(sweeps())
        return kind, doc
    if kind == "binary":  # never valid UTF-8
        return kind, b"\xff\xfe\x00" + draw(st.binary(max_size=64))
    return kind, draw(st.booleans())  # empty: no bytes or nothing but a comment


def write(directory: Path, kind: str, content: Any) -> Path:
    if kind == "directory":
        (directory / "cfg").mkdir()
        return directory / "cfg"
    path = directory / ("cfg.json" if kind == "json" else "cfg.toml")
    if kind == "toml":
        path.write_text(to_toml(content), encoding="utf-8")
    elif kind == "json":
        path.write_text(json.dumps(content, ensure_ascii=False), encoding="utf-8")
    elif kind == "binary":
        path.write_bytes(content)
    else:
        path.write_text("# nothing but a comment\n" if content else "")
    return path


def _no_run(*args, **kwargs):
    raise AssertionError("a fuzzed config was accepted and a run started")


@settings(max_examples=250, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                   HealthCheck.data_too_large])
@given(config_files())
def test_malformed_configs_exit_2_with_one_line(case):
    kind, content = case
    with tempfile.TemporaryDirectory() as tmp, mock.patch.object(engine, "run", _no_run):
        tmp = Path(tmp)
        path = write(tmp, kind, content)
        err, out = io.StringIO(), io.StringIO()
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
            status = cli.main(["run", str(path), "--out", str(tmp / "out"), "--quiet"])
        lines = err.getvalue().splitlines()
        assert status == 2, (kind, err.getvalue())
        assert len(lines) == 1 and lines[0].startswith("qran: error: "), err.getvalue()
        assert "Traceback" not in err.getvalue() and not out.getvalue()
        assert not (tmp / "out").exists() and not (tmp / "out.ckpt").exists()
