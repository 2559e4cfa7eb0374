"""One set of CLI conventions: every console command's ``--help``, parsed, and the shared flags checked to mean the same.

The commands are the ``[project.scripts]`` of ``pyproject.toml`` (each also runs as ``python -m MODULE``),
with their subcommands. For every option the help must show its default (an unset default says what
"unset" means), and a flag that several commands share must mean the same thing in each:

- ``--threads N``: CPU threads, ``0: automatic`` (1 when other processes already fill the cores, else all);
- ``--workers N``: worker processes, default 0 = ``one per CPU core``;
- ``--no-progress``: no progress bar (``--quiet`` survives only as an alias);
- ``--gestures`` / ``--classes``: names, ``space- or comma-separated`` (both forms parse to one list);
- ``--policy NAME``: a policy by its registry name; its parameters are ``--policy-params FILE``;
- ``--sensing``, ``--backend``, ``--pool``: the same choices and defaults.

Help texts that name a document name one that ships in the repository.
"""

from __future__ import annotations

import importlib
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SCRIPTS: dict[str, str] = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["scripts"]
# Subcommands that are not argparse subparsers (their first word is dispatched by main itself).
FIRST_WORDS = {"sg-deploy": ["doctor"]}
OUTPUT_FILES = {"report.md", "eval.md", "loso.md", "adaptation.md"}   # files commands write, not documents to read


@dataclass(frozen=True)
class Option:
    flags: tuple[str, ...]
    metavar: str
    help: str
    default: str | None      # the text after "(default: ", None when the help shows none
    required: bool


@dataclass(frozen=True)
class Help:
    command: str              # e.g. "sg-segments export"
    text: str
    options: dict[str, Option]


def _main(target: str):
    module, func = target.split(":")
    return getattr(importlib.import_module(module), func)


def _required_flags(usage: str) -> set[str]:
    """Flags written outside [] in the usage line(s): the required ones."""
    depth, required = 0, set()
    for token in re.findall(r"\[|\]|[^\s\[\]]+", usage):
        if token == "[":
            depth += 1
        elif token == "]":
            depth -= 1
        elif depth == 0 and token.startswith("--"):
            required.add(token)
    return required


def parse_help(command: str, text: str) -> Help:
    """The options of one ``--help`` text (printed wide enough that an option's help is one line)."""
    usage = text.split("\n\n", 1)[0]
    required = _required_flags(usage)
    entries: list[list[str]] = []
    in_options = False
    for line in text.splitlines():
        if re.match(r"^\S.*:$", line):      # a section title ("options:", "positional arguments:")
            in_options = line.startswith("options")
            continue
        if not in_options or not line.strip():
            continue
        if re.match(r"^  -", line):
            entries.append([line.strip()])
        elif entries and line.startswith("   "):
            entries[-1].append(line.strip())
    options = {}
    for lines in entries:
        parts = re.split(r"\s{2,}", lines[0], maxsplit=1)
        head, first_help = parts[0], (parts[1] if len(parts) > 1 else "")
        help_text = " ".join([first_help, *lines[1:]]).strip()
        flags = tuple(tok for alt in head.split(", ") for tok in alt.split()[:1])
        metavar = head.split(", ")[0].split()[1] if len(head.split(", ")[0].split()) > 1 else ""
        default = re.search(r"\(default: (.*)\)$", help_text)
        option = Option(flags, metavar, help_text, default.group(1) if default else None,
                        any(f in required for f in flags))
        for flag in flags:
            options[flag] = option
    return Help(command, text, options)


def _subcommands(text: str) -> list[str]:
    usage = text.split("\n\n", 1)[0]
    found = re.search(r"\{([a-z,\-]+)\} \.\.\.", usage)   # a subparser (an option's choices have no "...")
    return found.group(1).split(",") if found else []


@pytest.fixture(scope="module")
def helps() -> dict[str, Help]:
    """Every command's and subcommand's help, printed 1000 columns wide (no wrapping)."""
    import contextlib
    import io

    mp = pytest.MonkeyPatch()
    mp.setenv("COLUMNS", "1000")
    out: dict[str, Help] = {}

    def grab(target: str, words: list[str]) -> str:
        buffer = io.StringIO()
        with contextlib.redirect_stdout(buffer), pytest.raises(SystemExit) as exit_info:
            _main(target)([*words, "--help"])
        assert exit_info.value.code in (0, None), (target, words)
        return buffer.getvalue()

    try:
        for name, target in sorted(SCRIPTS.items()):
            text = grab(target, [])
            out[name] = parse_help(name, text)
            for word in _subcommands(text) + FIRST_WORDS.get(name, []):
                out[f"{name} {word}"] = parse_help(f"{name} {word}", grab(target, [word]))
    finally:
        mp.undo()
    return out


# --- entry points ---------------------------------------------------------------------------------


def test_every_module_with_a_main_is_a_console_command():
    targets = set(SCRIPTS.values())
    missing = []
    for package in ("sg", "sim", "scenarios"):
        for path in sorted((REPO / package).rglob("*.py")):
            text = path.read_text()
            if not re.search(r"^def main\(", text, re.M) or "__main__" not in text and path.name != "__main__.py":
                continue
            module = ".".join(path.relative_to(REPO).with_suffix("").parts)
            if f"{module}:main" not in targets:
                missing.append(module)
    assert not missing, f"modules with a main() but no [project.scripts] entry: {missing}"
    for name, target in SCRIPTS.items():
        assert callable(_main(target)), name
        assert name.startswith("sg-"), name


# --- help shows defaults --------------------------------------------------------------------------


@pytest.mark.parametrize("name", sorted(SCRIPTS))
def test_help_shows_every_default(helps, name):
    problems = []
    for command, h in helps.items():
        if command.split()[0] != name:
            continue
        for flag, option in h.options.items():
            if flag != option.flags[0] or flag in ("-h", "--help") or option.required:
                continue
            if option.default is None:
                problems.append(f"{command} {flag}: no default in its help")
            elif option.default == "None" and "unset" not in option.help:
                problems.append(f"{command} {flag}: default None, and the help does not say what unset means")
    assert not problems, "\n".join(problems)


# --- shared flags mean the same thing -------------------------------------------------------------

THREADS = "0: automatic"
WORKERS = "0: one per CPU core"
LISTS = "space- or comma-separated"


def _check(flag: str, option: Option) -> str | None:
    """What is wrong with ``option`` under the convention of ``flag``; None when it keeps it."""
    h = option.help
    if flag == "--threads":
        if THREADS not in h or not (option.default or "").isdigit():
            return f"needs {THREADS!r} and an integer default"
    elif flag == "--workers":
        if WORKERS not in h or option.default != "0":
            return f"needs {WORKERS!r} and default 0"
    elif flag == "--no-progress":
        if not h.startswith("no progress bar") or option.default != "False":
            return "needs help 'no progress bar' and default False"
    elif flag in ("--gestures", "--classes"):
        if LISTS not in h or option.metavar != "NAME":
            return f"needs metavar NAME and {LISTS!r}"
    elif flag == "--policy":
        if option.metavar != "NAME" or "registry name" not in h or option.default != "conservative":
            return "needs metavar NAME, 'registry name' and default conservative (parameters: --policy-params FILE)"
    elif flag == "--policy-params":
        if option.metavar != "FILE":
            return "needs metavar FILE"
    elif flag == "--sensing":
        if "{rendered,ground-truth,pixels}" != option.metavar or option.default != "rendered":
            return "needs choices {rendered,ground-truth,pixels} (sim.sensors.SENSING_MODES) and default rendered"
    elif flag == "--backend":
        if set(option.metavar.strip("{}").split(",")) != {"torch", "onnx", "auto"} or option.default != "torch":
            return "needs choices torch, onnx, auto and default torch"
    elif flag == "--pool":
        if not set(option.metavar.strip("{}").split(",")) <= {"lab", "adapt", "live", "heldout"}:
            return "needs choices among lab, adapt, live, heldout"
    elif flag == "--quiet":
        if "--no-progress" not in option.flags:
            return "--quiet is only an alias of --no-progress"
    return None


SHARED = ("--threads", "--workers", "--no-progress", "--gestures", "--classes", "--policy", "--policy-params",
          "--sensing", "--backend", "--pool", "--quiet")


@pytest.mark.parametrize("flag", SHARED)
def test_shared_flags_mean_the_same_thing(helps, flag):
    users = {c: h.options[flag] for c, h in helps.items() if flag in h.options}
    assert users, f"no command has {flag}"
    problems = {c: _check(flag, o) for c, o in users.items()}
    problems = {c: p for c, p in problems.items() if p}
    assert not problems, "\n".join(f"{c} {flag}: {p} (help: {users[c].help!r})" for c, p in problems.items())


# --- list flags: space- and comma-separated parse alike --------------------------------------------

# (module with build_parser, words before the flag: subcommand and required options, flag)
LIST_CASES = [
    ("scenarios.greeter", [], "--gestures"),
    ("scenarios.conditions.__main__", [], "--gestures"),
    ("scenarios.env.traces", ["--out", "x.npz"], "--gestures"),
    ("sim.motion.__main__", ["build", "--pool", "lab", "--out", "x"], "--gestures"),
    ("sim.motion.__main__", ["sheet", "--out", "x.png"], "--gestures"),
    ("sim.motion.__main__", ["separability"], "--gestures"),
    ("sg.recognition.train", ["--data", "x", "--out", "x"], "--classes"),
    ("sg.recognition.evaluate", ["--data", "x", "--out", "x"], "--classes"),
    ("sg.recognition.model", [], "--classes"),
    ("sg.adaptation.adapt", ["--base", "x", "--rehearsal", "x", "--pseudo", "x", "--out", "x"], "--classes"),
    ("sg.adaptation.segments.__main__", ["export", "--store", "x", "--out", "x"], "--classes"),
    ("sg.adaptation.segments.__main__", ["label", "--store", "x"], "--classes"),
    ("sg.adaptation.segments.__main__", ["review", "--store", "x"], "--classes"),
    ("sim.dataset", ["--out", "x"], "--classes"),
]


def test_the_list_cases_cover_every_command_with_a_list_flag(helps):
    by_module = {target.split(":")[0]: name for name, target in SCRIPTS.items()}
    covered = {(f"{by_module[m]} {words[0]}" if words and not words[0].startswith("-") else by_module[m], flag)
               for m, words, flag in LIST_CASES}
    having = {(c, f) for c, h in helps.items() for f in ("--gestures", "--classes") if f in h.options}
    assert having == covered


@pytest.mark.parametrize("module,words,flag", LIST_CASES, ids=[f"{m} {' '.join(w[:1])} {f}" for m, w, f in LIST_CASES])
def test_list_flags_parse_space_and_comma_separated_alike(module, words, flag):
    parser = importlib.import_module(module).build_parser()
    dest = flag.lstrip("-").replace("-", "_")
    spaced = getattr(parser.parse_args([*words, flag, "stop", "wave"]), dest)
    commas = getattr(parser.parse_args([*words, flag, "stop,wave"]), dest)
    mixed = getattr(parser.parse_args([*words, flag, "stop,", "wave"]), dest)
    assert spaced == commas == mixed == ["stop", "wave"]


# --- what some flags do ---------------------------------------------------------------------------


def test_greeter_policy_is_a_registry_name_and_reads_the_older_file_form(capsys):
    from scenarios.greeter import build_parser, config_from_args
    from scenarios.trial import ProtocolError

    paper = str(REPO / "policies" / "params" / "paper.json")
    parse = lambda *a: config_from_args(build_parser().parse_args(list(a)))  # noqa: E731
    assert parse().policy is None
    assert parse("--policy", "conservative", "--policy-params", paper).policy == paper
    assert parse("--policy-params", paper).policy == paper
    assert parse("--policy", paper).policy == paper                      # the older spelling, with a warning
    assert "--policy-params" in capsys.readouterr().err
    with pytest.raises(ProtocolError, match="not a registered policy"):
        parse("--policy", "nope")
    with pytest.raises(ProtocolError, match="give the parameter file once"):
        parse("--policy", paper, "--policy-params", paper)


def test_workers_0_means_one_per_cpu_core():
    import os

    from scenarios.greeter import build_parser, config_from_args

    assert config_from_args(build_parser().parse_args([])).workers == (os.cpu_count() or 1)
    assert config_from_args(build_parser().parse_args(["--workers", "1"])).workers == 1


def test_tune_never_replaces_an_existing_file_unless_asked(tmp_path, capsys):
    from scenarios.env.traces import synthetic_traces
    from scenarios.tune import main
    from sg.core.types import ALL_CLASSES

    traces = tmp_path / "lab.npz"
    synthetic_traces(ALL_CLASSES, participants=1, seed=2, pool="lab").save(traces)
    committed = tmp_path / "tuned.json"
    committed.write_text("{}\n")
    base = ["--traces", str(traces), "--budget", "2", "--no-progress"]
    assert main([*base, "--out", str(committed), "--run-dir", str(tmp_path / "r1")]) == 2
    assert "exists; pass --force" in capsys.readouterr().err and committed.read_text() == "{}\n"
    assert not (tmp_path / "r1").exists()                                   # refused before any work
    assert main([*base, "--run-dir", str(tmp_path / "r2")]) == 0           # default: into the run folder
    assert (tmp_path / "r2" / "tuned.json").is_file() and committed.read_text() == "{}\n"
    assert main([*base, "--out", str(committed), "--force", "--run-dir", str(tmp_path / "r3")]) == 0
    assert committed.read_text() != "{}\n"
    from scenarios.tune import build_parser

    assert build_parser().get_default("out") is None


# --- documents ------------------------------------------------------------------------------------


def test_help_texts_name_documents_that_ship(helps):
    shipped = {str(p.relative_to(REPO)) for p in REPO.rglob("*.md") if ".venv" not in p.parts}
    problems = []
    for command, h in helps.items():
        for doc in set(re.findall(r"(?<![\w.])((?:[\w-]+/)*[\w-]+\.md)\b", h.text)):
            if doc in OUTPUT_FILES:
                continue
            if doc not in shipped:
                problems.append(f"{command}: names {doc}, which the repository does not ship")
    assert not problems, "\n".join(problems)
    top = [c for c in helps if " " not in c]
    pointless = [c for c in top if not re.search(r"docs/\w+\.md", helps[c].text)]
    assert not pointless, f"commands whose help points to no document under docs/: {pointless}"
