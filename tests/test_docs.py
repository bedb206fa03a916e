"""Documented means tested: every shell command and Python block of README.md and docs/*.md
runs, extracted from the files at test time, so that a page that drifts from the code fails.

How (docs/index.md, "How the docs are tested"):

- Fenced blocks are tagged: ``bash`` and ``python`` blocks run, ``text`` (and the other
  tags in ``QUIET``) do not.  The blocks of one page run in order in one scratch folder that
  holds the repository's tracked files (so a later block finds what an earlier one wrote),
  each in a fresh process; Python blocks as written, complete with their imports.
- Shell commands run as ``.venv/bin/python ...`` (the project's interpreter), shrunk by
  ``SHRINK``: ``--episodes N`` becomes ``--episodes 2``, ``train.ppo`` and ``train.marl`` get
  ``--timesteps`` ``SHORT_TIMESTEPS``, ``train.demo`` gets ``--skip-experiments --episodes 2``,
  ``rmp_gym.robotarium.acceptance`` runs one run per case of one leg and ``SHORT_ITERATIONS``
  steps.
- A block line ``# not run by the docs test: <reason>`` marks what follows it in the block
  as too long or impossible here (hours-long studies, the real testbed): its commands only
  have their arguments checked by the program's own parser (``tests/argcheck.py``), a Python
  block is only compiled.  A command that ``.ci/run`` runs itself (the install, the test
  suite) is left to CI; any other command must be ``.venv/bin/python``.
- Commands quoted in prose (```python -m module --arg ...```) have their arguments checked.
- A page whose blocks need an optional extra says so in a line
  ``<!-- docs test needs: module, ... -->``; without those modules it is skipped, and the
  extra's own step of ``.ci/run`` runs it.
"""

from __future__ import annotations

import importlib.util
import os
import re
import shlex
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
FENCE = re.compile(r"^```([\w-]*)[ \t]*\n(.*?)^```[ \t]*$", re.S | re.M)
RUN = ("bash", "python")
QUIET = ("text", "toml", "json", "yaml")
MARKER = "# not run by the docs test:"
PYTHON = ".venv/bin/python"
#: the steps of the training commands in the docs test
SHORT_TIMESTEPS = 2048
#: the episodes of the evaluation commands in the docs test
SHORT_EPISODES = 2
#: the runs (each case one) and steps of the Robotarium acceptance command in the docs test
SHORT_ITERATIONS = 150
NEEDS = re.compile(r"^<!-- docs test needs: ([\w, ]+) -->$", re.M)
INLINE = re.compile(r"`((?:\.venv/bin/)?python -m [^`\n]+)`")


@dataclass(frozen=True)
class Block:
    """A fenced block: its page, first line (1-based, the fence), tag and text."""

    doc: Path
    line: int
    lang: str
    text: str

    @property
    def where(self) -> str:
        return f"{self.doc.relative_to(ROOT)}:{self.line}"


@dataclass(frozen=True)
class Command:
    """One shell command of a block: its words, where it is, and why it is not run (or
    ``None``: it runs)."""

    argv: tuple[str, ...]
    where: str
    skip: str | None


def blocks(doc: Path) -> list[Block]:
    """The fenced blocks of a Markdown page, in order."""
    text = doc.read_text(encoding="utf-8")
    return [
        Block(doc, text[: m.start()].count("\n") + 1, m.group(1), m.group(2))
        for m in FENCE.finditer(text)
    ]


def commands(block: Block) -> list[Command]:
    """The shell commands of a ``bash`` block: continuation lines joined, comments dropped,
    ``&&`` chains split; those after a ``MARKER`` line carry its reason."""
    skip, out = None, []
    lines = block.text.replace("\\\n", " ").splitlines()
    for n, line in enumerate(lines):
        stripped = line.strip()
        if stripped.startswith(MARKER):
            skip = stripped[len(MARKER) :].strip() or None
            if skip is None:
                raise ValueError(f"{block.where}: the marker gives no reason")
            continue
        words = shlex.split(stripped, comments=True)
        chain: list[str] = []
        for word in [*words, "&&"]:
            if word != "&&":
                chain.append(word)
            elif chain:
                out.append(Command(tuple(chain), f"{block.where} (command {n + 1})", skip))
                chain = []
    return out


def shrink(argv: tuple[str, ...]) -> list[str]:
    """A documented command as the docs test runs it (see the module docstring)."""
    args = list(argv)
    for i, word in enumerate(args[:-1]):
        if word == "--episodes":
            args[i + 1] = str(min(int(args[i + 1]), SHORT_EPISODES))
    module = args[2] if len(args) > 2 and args[1] == "-m" else None
    if module in ("train.ppo", "train.marl") and "--timesteps" not in args:
        args += ["--timesteps", str(SHORT_TIMESTEPS)]
    if module == "train.demo" and "--skip-experiments" not in args:
        args += ["--skip-experiments", "--episodes", str(SHORT_EPISODES)]
    if module == "rmp_gym.robotarium.acceptance":
        args = [w if p != "--runs" else "1" for p, w in zip(["", *args], args)]
        if "--iterations" not in args:
            args += ["--legs", "1", "--iterations", str(SHORT_ITERATIONS)]
    return args


def sandbox(tmp: Path) -> Path:
    """A scratch folder with the repository's tracked top-level entries linked in and
    ``.venv`` linking this interpreter's environment."""
    listed = subprocess.run(
        ["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=False
    ).stdout.split()
    tops = {Path(f).parts[0] for f in listed} or {p.name for p in ROOT.iterdir()}
    for name in sorted(tops - {".venv", ".git"}):
        if (ROOT / name).exists():
            (tmp / name).symlink_to(ROOT / name)
    (tmp / ".venv").symlink_to(Path(sys.prefix))
    return tmp


def ci_commands() -> set[str]:
    """The commands ``.ci/run`` runs itself (as ``shlex.join`` writes them)."""
    text = (ROOT / ".ci" / "run").read_text(encoding="utf-8")
    return {shlex.join(c.argv) for c in commands(Block(ROOT / ".ci" / "run", 1, "bash", text))}


def run(argv: list[str], cwd: Path, timeout: float = 900) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(cwd), "MPLBACKEND": "Agg"}
    try:
        return subprocess.run(
            argv, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout, check=False
        )
    except subprocess.TimeoutExpired as err:
        out = (err.stdout or b"").decode(errors="replace") if isinstance(err.stdout, bytes) else ""
        return subprocess.CompletedProcess(argv, -1, out, f"timed out after {timeout:.0f} s")


def check_arguments(argv: list[str], cwd: Path) -> str | None:
    """Why ``argv`` (a ``.venv/bin/python`` command) does not parse, or ``None``."""
    rest = argv[1:]
    if rest[:1] == ["-c"]:
        compile(rest[1], "<-c>", "exec")
        return None
    if rest[:1] == ["-m"] and importlib.util.find_spec(rest[1].split(".")[0]) is None:
        return None  # an optional extra that is not installed here (tests/test_zoo.py)
    done = run([sys.executable, str(ROOT / "tests" / "argcheck.py"), *rest], cwd, timeout=300)
    if done.returncode != 0 or "arguments accepted" not in done.stdout:
        return (done.stdout + done.stderr)[-2000:]
    return None


def check_command(cmd: Command, cwd: Path) -> str | None:
    """Run (or, if marked, check) one documented command; why it failed, or ``None``."""
    argv = list(cmd.argv)
    if shlex.join(argv) in ci_commands():
        return None  # .ci/run runs it itself (the install, the test suite)
    if argv[0] != PYTHON:
        return f"only {PYTHON} commands run here, or those .ci/run runs itself"
    if cmd.skip is not None:
        return check_arguments(argv, cwd)
    done = run([sys.executable, *shrink(cmd.argv)[1:]], cwd)
    if done.returncode != 0:
        return f"exit {done.returncode}\n{(done.stdout + done.stderr)[-3000:]}"
    return None


def check_python(block: Block, cwd: Path) -> str | None:
    """Run (or, if marked, compile) one Python block; why it failed, or ``None``."""
    if MARKER in block.text:
        compile(block.text, block.where, "exec")
        return None
    script = cwd / f"_doc_block_{block.line}.py"
    script.write_text(block.text, encoding="utf-8")
    done = run([sys.executable, script.name], cwd)
    if done.returncode != 0:
        return (done.stdout + done.stderr)[-3000:]
    return None


def runnable(doc: Path) -> bool:
    return any(b.lang in RUN for b in blocks(doc))


def needs(doc: Path) -> list[str]:
    """The modules of an optional extra that a page's blocks import, from its line
    ``<!-- docs test needs: a, b -->`` (none without one)."""
    found = NEEDS.search(doc.read_text(encoding="utf-8"))
    return [m.strip() for m in found.group(1).split(",")] if found else []


@pytest.mark.parametrize("doc", [d for d in DOCS if runnable(d)], ids=lambda d: d.name)
def test_every_block_of_the_page_runs_as_written(doc, tmp_path):
    for module in needs(doc):  # its extra's own CI step runs the page (.ci/run)
        pytest.importorskip(module)
    cwd, failures = sandbox(tmp_path), []
    for block in blocks(doc):
        if block.lang == "python":
            why = check_python(block, cwd)
            if why:
                failures.append(f"{block.where} (python):\n{why}")
        elif block.lang == "bash":
            for cmd in commands(block):
                why = check_command(cmd, cwd)
                if why:
                    failures.append(f"{cmd.where}: {shlex.join(cmd.argv)}\n{why}")
    assert not failures, "\n\n".join(failures)


def test_every_block_is_tagged():
    bad = [
        f"{b.where}: ```{b.lang}" for doc in DOCS for b in blocks(doc) if b.lang not in RUN + QUIET
    ]
    assert not bad, "untagged or unknown block languages:\n" + "\n".join(bad)


def test_every_command_uses_the_project_interpreter_or_is_a_ci_step():
    bad = []
    for doc in DOCS:
        for block in blocks(doc):
            if block.lang == "bash":
                for cmd in commands(block):
                    if cmd.argv[0] != PYTHON and shlex.join(cmd.argv) not in ci_commands():
                        bad.append(f"{cmd.where}: {shlex.join(cmd.argv)}")
    assert not bad, "\n".join(bad)


def inline_commands() -> list[tuple[str, str]]:
    """Commands quoted in the prose of the pages (outside fenced blocks)."""
    found = []
    for doc in DOCS:
        prose = FENCE.sub("", doc.read_text(encoding="utf-8"))
        found += [(doc.name, m.group(1)) for m in INLINE.finditer(prose)]
    return found


def test_commands_quoted_in_prose_parse(tmp_path):
    cwd, failures = sandbox(tmp_path), []
    for doc, text in inline_commands():
        argv = shlex.split(text)
        module = argv[2]
        if importlib.util.find_spec(module.split(".")[0]) is None:
            failures.append(f"{doc}: `{text}`: no module {module}")
        elif len(argv) > 3:
            why = check_arguments([PYTHON, *argv[1:]], cwd)
            if why:
                failures.append(f"{doc}: `{text}`\n{why}")
    assert not failures, "\n\n".join(failures)


def test_commands_split_join_and_carry_the_marker():
    block = Block(
        ROOT / "README.md",
        1,
        "bash",
        "# a comment\n.venv/bin/python -m a --x 1 \\\n    --y 'two words'  # trailing\n"
        f"{MARKER} hours\n.venv/bin/python -m b && .venv/bin/python -m c\n",
    )
    got = [(c.argv, c.skip) for c in commands(block)]
    assert got == [
        ((PYTHON, "-m", "a", "--x", "1", "--y", "two words"), None),
        ((PYTHON, "-m", "b"), "hours"),
        ((PYTHON, "-m", "c"), "hours"),
    ]
    with pytest.raises(ValueError, match="gives no reason"):
        commands(Block(ROOT / "README.md", 1, "bash", f"{MARKER}\n.venv/bin/python -m a\n"))


def test_shrink_shortens_only_what_it_names():
    argv = (PYTHON, "-m", "train.evaluate", "--episodes", "50", "--seed", "50")
    assert shrink(argv)[3:] == ["--episodes", "2", "--seed", "50"]
    assert shrink((PYTHON, "-m", "train.ppo", "--out", "r"))[-2:] == ["--timesteps", "2048"]
    assert shrink((PYTHON, "-m", "train.marl", "--timesteps", "9"))[-1] == "9"
    assert shrink((PYTHON, "-m", "train.demo"))[3:] == ["--skip-experiments", "--episodes", "2"]
    acceptance = (PYTHON, "-m", "rmp_gym.robotarium.acceptance", "--runs", "20", "--json", "a")
    assert shrink(acceptance)[3:] == ["--runs", "1", "--json", "a", "--legs", "1"] + [
        "--iterations",
        str(SHORT_ITERATIONS),
    ]


def test_argcheck_refuses_wrong_arguments_and_runs_nothing(tmp_path):
    cwd = sandbox(tmp_path)
    ok = [PYTHON, "-m", "train.ppo", "--config", "c.toml", "--out", "never_written"]
    assert check_arguments(ok, cwd) is None
    assert not (cwd / "never_written").exists()
    why = check_arguments([PYTHON, "-m", "train.evaluate", "--env", "x", "[--qp-solver"], cwd)
    assert why is not None and "unrecognized arguments" in why or "required" in why


def test_a_page_names_the_extras_it_needs():
    """The clients' page needs its extra's modules; the README needs none."""
    assert needs(ROOT / "docs" / "clients.md") == ["torchrl", "skrl"]
    assert needs(ROOT / "README.md") == []
