"""The docs say what is true: their commands parse, and the repository names no one machine's folders.

- Every ``s2r ...`` line of a ```bash block in README.md, docs/*.md, docs/benchmarks/*.md and the zoo's README is
  parsed by the real ``s2r`` parser (nothing runs), its sub-command's ``--help`` exits 0, and every ``zoo:NAME`` it
  names is in the zoo. A line may start with ``nice -n N``, ``VAR=value`` assignments or ``.venv/bin/``.
- The docs and the zoo cards describe the present: no numbered sessions or rounds of work, and every `NAME.md` a
  tracked file cites exists (the DESIGN.md class of stale reference).
- The guides (README, CLI, ARCHITECTURE, EXTENDING) name code that exists: files, dotted names, and the names a
  table cell gives for a module.
- No tracked text file outside ``tests/`` holds an absolute path of a run or scratch folder (``/work/``,
  ``/tmp/``, ``/root/``, ``/home/``): docs and cards write ``DIR``, ``RUN``, ``OUT`` or ``$BOP_PATH`` instead.
"""

from __future__ import annotations

import ast
import importlib
import re
import shlex
import subprocess
from pathlib import Path

import pytest

from posemodels import zoo
from posemodels.commands import build_parser, main

ROOT = Path(__file__).resolve().parents[1]
DOCS = ["README.md", *sorted(str(p.relative_to(ROOT)) for p in (ROOT / "docs").rglob("*.md")),
        "posemodels/zoo/README.md"]
PREFIX = re.compile(r"^(?:\w+=\S*\s+)*(?:nice(?:\s+-n\s*-?\d+)?\s+)?(?:\.venv/bin/)?")
FENCE = re.compile(r"^```bash\n(.*?)^```", re.S | re.M)


ASSIGN = re.compile(r"^(?:export\s+)?([A-Z_][A-Z0-9_]*)=(\"[^\"]*\"|'[^']*'|\S*)\s*(?:#.*)?$")


def s2r_commands(text: str) -> list[str]:
    """The ``s2r`` command lines of the ```bash blocks of ``text``: continuation lines joined, ``a; b`` split, and
    ``$NAME`` replaced where the block assigns ``NAME=...`` (others, such as ``$BOP_PATH``, stay as written)."""
    out = []
    for block in FENCE.findall(text):
        names: dict[str, str] = {}
        for line in block.replace("\\\n", " ").splitlines():
            if m := ASSIGN.match(line.strip()):
                names[m.group(1)] = m.group(2).strip("\"'")
                continue
            for part in re.split(r";\s+(?=s2r\b)", line.strip()):
                part = PREFIX.sub("", part)
                for name, value in names.items():
                    part = re.sub(rf"\${name}\b", lambda _m, v=value: v, part)
                if part == "s2r" or part.startswith("s2r "):
                    out.append(part)
    return out


def _documented() -> list[tuple[str, str]]:
    return [(doc, cmd) for doc in DOCS for cmd in s2r_commands((ROOT / doc).read_text())]


def test_the_docs_have_commands_to_check():
    docs = {doc for doc, _ in _documented()}
    assert "README.md" in docs and "docs/CLI.md" in docs


def test_s2r_commands_splits_blocks_and_skips_comments():
    text = "x\n```bash\ns2r info D   # a comment\n# s2r gone\nmake demo\ns2r a \\\n  --b c\n```\n```text\ns2r no\n```\n"
    assert s2r_commands(text) == ["s2r info D   # a comment", "s2r a    --b c"]
    assert s2r_commands("```bash\nX=1 nice -n 10 .venv/bin/s2r info D\n```\n") == ["s2r info D"]
    text = '```bash\nS="--set a=1"\ns2r generate x --out D $S $BOP_PATH; s2r info D\n```\n'
    assert s2r_commands(text) == ["s2r generate x --out D --set a=1 $BOP_PATH", "s2r info D"]


@pytest.mark.parametrize(("doc", "command"), _documented())
def test_documented_command_parses(doc, command, capsys):
    try:
        words = shlex.split(command, comments=True)[1:]
    except ValueError as e:  # unbalanced quotes
        pytest.fail(f"{doc}: {command!r} is not one shell line: {e}")
    try:
        build_parser().parse_args(words)
    except SystemExit as e:  # argparse refuses: an unknown command or option, a bad value
        pytest.fail(f"{doc}: {command!r} does not parse: {capsys.readouterr().err.strip()} (exit {e.code})")
    sub = [w for w in words if not w.startswith("-")][:2]
    chain = sub[:2] if sub[:1] and sub[0] in ("evaluate", "zoo") else sub[:1]
    with pytest.raises(SystemExit) as e:
        main([*chain, "--help"])
    assert e.value.code == 0, (doc, command)
    for name in re.findall(r"zoo:([A-Za-z0-9_]+)", command):
        assert name in zoo.names() or name == "NAME", f"{doc}: {command!r} names zoo:{name}, not in the zoo"


# Absolute paths a tracked file may hold: system paths, the same on every machine, each with its reason.
ALLOWED = {
    "/proc/": "Linux process and CPU information (/proc/cpuinfo, /proc/meminfo)",
    "/dev/": "devices (/dev/null, /dev/dri)",
    "/usr/": "system programs and libraries (/usr/bin/chromium, /usr/lib)",
    "/etc/": "system configuration (/etc/os-release)",
    "/sys/": "kernel information",
    "/opt/": "system-wide installs",
}
# Run and scratch folders of one machine: never in tracked files outside tests/.
FORBIDDEN = re.compile(r"(?<![\w.$}/-])/(work|tmp|root|home)/")
# Makefile's throw-away venvs of `make lock` / `make test-latest` are overridable defaults, not a run's output.
ALLOWED_LINES = {"Makefile": ("LOCK_VENV", "LATEST_VENV")}


def tracked_text_files() -> list[Path]:
    names = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True).stdout
    out = []
    for name in names.decode().split("\0"):
        if not name or name.startswith("tests/"):
            continue
        path = ROOT / name
        try:
            path.read_text(encoding="utf-8")
        except (UnicodeDecodeError, FileNotFoundError, IsADirectoryError):
            continue  # binary (weights, images) or deleted in the working tree
        out.append(path)
    return out


def machine_paths(text: str, name: str = "") -> list[str]:
    """The lines of ``text`` that name a run or scratch folder by absolute path."""
    skip = ALLOWED_LINES.get(name, ())
    return [line.strip() for line in text.splitlines()
            if FORBIDDEN.search(line) and not any(line.lstrip().startswith(s) for s in skip)]


def test_machine_paths_rule():
    assert machine_paths("see /work/runs/g2l/last.pt\nopen /tmp/x") == ["see /work/runs/g2l/last.pt", "open /tmp/x"]
    assert machine_paths("cat /proc/cpuinfo > /dev/null; /usr/bin/chromium; /etc/os-release") == []
    assert machine_paths("$BOP_PATH/lmo, DIR/test, RUN/last.pt, out/demo, ~/.cache/x") == []
    assert machine_paths("LOCK_VENV ?= /tmp/s2r-lock-venv", "Makefile") == []


def test_no_machine_paths_in_tracked_files():
    bad = [f"{p.relative_to(ROOT)}: {line[:160]}" for p in tracked_text_files()
           for line in machine_paths(p.read_text(encoding="utf-8"), str(p.relative_to(ROOT)))]
    assert not bad, f"{len(bad)} lines name one machine's folders (write DIR, RUN, OUT or $BOP_PATH):\n" + "\n".join(
        bad[:40])


# Numbered rounds of work ("the third session", "round 2"): the docs say what is true now, with dated rows.
DIARY = re.compile(r"\b(?:(?:first|second|third|fourth|fifth|sixth|seventh|eighth|ninth|tenth|last|this|next|previous)"
                   r"\s+(?:session|round)|(?:session|round)\s+\d+)\b", re.I)


def test_diary_rule():
    assert DIARY.findall("in the third session; round 2; Round 3 (shipped)") == ["third session", "round 2", "Round 3"]
    assert DIARY.findall("pre-emptive rounds, round trips, measured 2026-12-20") == []


def test_docs_and_cards_have_no_numbered_sessions():
    files = [ROOT / d for d in DOCS] + sorted((ROOT / "posemodels" / "zoo").glob("*.json"))
    bad = [f"{p.relative_to(ROOT)}: {m.group(0)!r}" for p in files for m in DIARY.finditer(p.read_text())]
    assert not bad, "numbered sessions or rounds (write the date and what was measured):\n" + "\n".join(bad)


# Markdown files the code writes (study and evaluation reports), not documents of the repository.
WRITTEN_MD = {"report.md", "summary.md"}
MD_REF = re.compile(r"(?<![\w/.:-])((?:\.\./|[\w-]+/)*[\w.-]+\.md)\b")


def missing_md_refs(path: Path, text: str) -> list[str]:
    """The ``*.md`` files that ``text`` (of tracked file ``path``) names and the repository lacks; a name is looked
    up from the root, beside ``path``, and in ``docs/`` and ``docs/benchmarks/`` (how the docs cite each other)."""
    out = []
    for ref in MD_REF.findall(text):
        if Path(ref).name in WRITTEN_MD or ref.startswith("../shared/"):  # outputs; the shared folder beside the repo
            continue
        bases = (ROOT, path.parent, ROOT / "docs", ROOT / "docs" / "benchmarks")
        if not any((b / ref).exists() for b in bases):
            out.append(ref)
    return out


def test_missing_md_refs_rule():
    assert missing_md_refs(ROOT / "synth" / "render.py", "see DESIGN.md and docs/ARCHITECTURE.md, CLI.md") == [
        "DESIGN.md"]
    assert missing_md_refs(ROOT / "x.py", "writes DIR/report.md; https://host/a/b.md") == []


def test_cited_markdown_files_exist():
    bad = [f"{p.relative_to(ROOT)}: {ref}" for p in tracked_text_files()
           for ref in missing_md_refs(p, p.read_text(encoding="utf-8"))]
    assert not bad, "documents cited but not in the repository:\n" + "\n".join(bad)


# The guides name code: files, dotted names and the names a table cell says a module defines must exist.
GUIDES = ["README.md", "docs/CLI.md", "docs/ARCHITECTURE.md", "docs/EXTENDING.md"]
PACKAGES = ("synth", "eval", "posemodels")


def resolves(dotted: str) -> bool:
    """``pkg.module.attr...`` names an importable module and attributes of it."""
    parts = dotted.split(".")
    for i in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:i]))
        except ModuleNotFoundError:
            continue
        for attr in parts[i:]:
            if not hasattr(obj, attr):
                return False
            obj = getattr(obj, attr)
        return True
    return False


def module_defines(path: Path) -> set[str]:
    """Classes, functions and assigned names anywhere in the module at ``path`` (methods included)."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    names = {n.name for n in ast.walk(tree) if isinstance(n, ast.FunctionDef | ast.ClassDef)}
    for n in ast.walk(tree):
        targets = n.targets if isinstance(n, ast.Assign) else [n.target] if isinstance(n, ast.AnnAssign) else []
        names |= {t.id for t in targets if isinstance(t, ast.Name)}
    return names


def stale_code_names(text: str) -> list[str]:
    bad = []
    for tok in re.findall(r"`([^`\s]+)`", text):
        tok = tok.strip("(),:;")
        if re.fullmatch(rf"(?:{'|'.join(PACKAGES)}|benchmarks|tools|tests|examples)/[\w/.-]*", tok):
            if not re.search(r"[A-Z]{3,}", tok) and not (ROOT / tok).exists():  # NAME.py, KIND.yaml: placeholders
                bad.append(tok)
        elif re.fullmatch(rf"(?:{'|'.join(PACKAGES)})(?:\.\w+)+", tok) and not resolves(tok):
            bad.append(tok)
    for path, inner in re.findall(rf"`((?:{'|'.join(PACKAGES)})/[\w/]+\.py)` \(([^)]*)\)", text):
        if (ROOT / path).exists():
            defined = module_defines(ROOT / path)
            bad += [f"{path}: {n}" for n in re.findall(r"`([\w.]+)`", inner)
                    if not n.startswith(PACKAGES) and any(part not in defined for part in n.split("."))]
    return bad


def test_stale_code_names_rule():
    assert stale_code_names("`synth/scene.py` (`PlacedObject`), `synth.bop.read_json`, `posemodels/NAME.py`") == []
    assert stale_code_names("`posemodels/detector.py`, `eval.studies.score_study`, `synth/scene.py` (`Nope`)") == [
        "posemodels/detector.py", "eval.studies.score_study", "synth/scene.py: Nope"]


@pytest.mark.parametrize("doc", GUIDES)
def test_guides_name_code_that_exists(doc):
    bad = stale_code_names((ROOT / doc).read_text(encoding="utf-8"))
    assert not bad, f"{doc} names code that is not there (renamed or moved?): {bad}"
