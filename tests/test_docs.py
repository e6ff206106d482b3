"""The documentation stands on its own and stays true to the code.

- docs/model.md's parameter table lists every config key with its default and range;
- README.md, docs/ and media/ refer to nothing outside the repository (no ``../`` that
  leaves it, no machine-local paths, no external spec sections, no issue numbers);
- .ci/run runs the README's test command, with the Slurm test switched on by the variable
  the README names.
"""

import dataclasses
import math
import re
from pathlib import Path

import pytest

from activegran import config

ROOT = Path(__file__).resolve().parent.parent
MODEL = ROOT / "docs" / "model.md"
TEXT_SUFFIXES = {".md", ".toml", ".json", ".csv", ".txt", ".jsonl"}


def table_rows() -> dict:
    """{"section.key": (default cell, range cell)} from the model's parameter table."""
    rows = {}
    for line in MODEL.read_text().splitlines():
        m = re.match(r"\|\s*`([a-z_]+\.[a-z_]+)`\s*\|(.*)\|\s*$", line)
        if m:
            cells = [c.strip() for c in m.group(2).split("|")]
            rows[m.group(1)] = (cells[-2], cells[-1])
    return rows


def number(text: str) -> float:
    text = text.strip().replace(" ", "")
    if text in ("inf", "-inf"):
        return float(text)
    if re.fullmatch(r"2\^(\d+)(-1)?", text):
        p = int(re.match(r"2\^(\d+)", text).group(1))
        return float(2**p - (1 if text.endswith("-1") else 0))
    return float(text)


def every_key():
    for sec, cls in config._SECTION_CLASSES.items():
        for f in dataclasses.fields(cls):
            yield f"{sec}.{f.name}", f


def test_every_config_key_is_in_the_model_table_with_its_default_and_range():
    rows = table_rows()
    keys = dict(every_key())
    assert set(rows) == set(keys), (sorted(set(keys) - set(rows)), sorted(set(rows) - set(keys)))
    for key, f in keys.items():
        default, rng = rows[key]
        assert default == config._toml_value(f.default), (key, default)
        m = f.metadata
        if m.get("choices"):
            assert [c.strip() for c in rng.split(",")] == list(m["choices"]), (key, rng)
        elif isinstance(f.default, bool):
            assert rng == "true, false", (key, rng)
        else:
            iv = re.match(r"([\[(])([^,]+),([^\])]+)([\])])", rng)
            assert iv, (key, rng)
            lo, hi = number(iv.group(2)), number(iv.group(3))
            want_lo = -math.inf if m["lo"] is None else float(m["lo"])
            want_hi = math.inf if m["hi"] is None else float(m["hi"])
            assert (lo, hi) == pytest.approx((want_lo, want_hi), rel=1e-12), (key, rng)
            assert (iv.group(1) == "(") == (m["lo_open"] or m["lo"] is None), (key, rng)
            assert (iv.group(4) == ")") == (m["hi_open"] or m["hi"] is None), (key, rng)


def documentation_files():
    yield ROOT / "README.md"
    for folder in ("docs", "media"):
        yield from sorted(p for p in (ROOT / folder).rglob("*") if p.suffix in TEXT_SUFFIXES)


def inside(path: Path, target: str) -> bool:
    """A relative link target of ``path`` that names an existing file of the repository."""
    if "://" in target:
        return False
    resolved = (path.parent / target).resolve()
    return resolved.is_relative_to(ROOT) and resolved.exists()


def test_the_documentation_refers_to_nothing_outside_the_repository():
    bad = {
        "an external spec": re.compile(r"\bSPEC\b"),
        "an issue number": re.compile(r"\bissues?\s*#?\d+", re.I),
        "a machine-local path": re.compile(r"(?<![\w.])/(tmp|work|home|root|mnt|scratch)/"),
        "a parent folder": re.compile(r"\.\./"),
    }
    found = []
    for path in documentation_files():
        for n, line in enumerate(path.read_text(errors="replace").splitlines(), 1):
            # a markdown link into the repository may go up a folder (docs/ -> media/)
            line = re.sub(r"\]\(([^)#\s]+)\)", lambda m, p=path: "]()" if inside(p, m[1]) else m[0],
                          line)
            for what, pattern in bad.items():
                if pattern.search(line):
                    found.append(f"{path.relative_to(ROOT)}:{n}: {what}: {line.strip()[:100]}")
    assert not found, "\n".join(found)
    # every relative markdown link points at a file of the repository
    for path in documentation_files():
        if path.suffix != ".md":
            continue
        for target in re.findall(r"\]\(([^)#\s]+)", path.read_text()):
            assert "://" in target or inside(path, target), (path.name, target)


def test_ci_runs_the_readme_test_command_with_the_slurm_test_on():
    readme = (ROOT / "README.md").read_text()
    ci = (ROOT / ".ci" / "run").read_text()
    command = "python3 -m venv .venv && . .venv/bin/activate && pip install -e '.[test]' && python -m pytest"
    assert f"    {command}\n" in readme                      # the fast tests
    assert f"    {command} --run-slow\n" in readme           # all of them: what CI runs
    assert f"{command} --run-slow" in ci.splitlines()
    from tests.test_slurm import ENV

    assert f"{ENV}=1" in readme and f"export {ENV}=1" in ci
    assert "scripts/slurm_local.sh start" in ci
