"""The README and the documentation site: they build, their generated pages are current, and
the commands they show cannot rot.

The command rule (also on docs/results/index.md): every shell command in README.md and
docs/**/*.md (fenced ``bash``/``sh`` blocks, and inline code that starts like a command) is
checked without running anything:

* ``python -m byot_ray...`` modules and ``benchmarks/*.py`` scripts accept every flag shown:
  their own argparse parser (captured where the program would parse its arguments) parses
  the command's arguments; a ``byot_ray.main`` command's config file and overrides load;
* a command runs without activating anything: ``.venv/bin/python``, ``.venv/bin/<tool>`` or
  ``make``; bare ``python`` only inside ``ray job submit ... --`` (the cluster's interpreter);
* ``make TARGET`` names a target of the Makefile;
* every repository path a page names exists (``path::test`` names a test in that file);
* a command that writes a file tracked by git, or into a folder of them (by a default
  ``--out``/``--plot``/``--report``/... or an explicit one), has a ``# reproduces: PATH ...``
  line above it in its block naming it.
"""

from __future__ import annotations

import argparse
import glob
import importlib.util
import re
import runpy
import shlex
import subprocess
import sys
from functools import lru_cache
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PAGES = [ROOT / "README.md"] + sorted((ROOT / "docs").rglob("*.md"))
TOP = ("configs", "benchmarks", "byot_ray", "docs", "scripts", "cluster", "tests", "notebooks")
TOP_FILES = ("Makefile", "pyproject.toml", "mkdocs.yml", "README.md")
COMMAND_START = re.compile(r"^(\.venv/bin/|python3? |make |bash |scripts/)")

# The files each program writes: (argparse dest, written unless any of these dests is true / only if this one is).
PRINTS_ONLY = ("best_screens", "choose", "export_runs", "time_iterations")  # the learning benchmark's modes that exit early
WRITES: dict[str, list[tuple[str, tuple[str, ...], str | None]]] = {
    "benchmarks/learning_minatar.py": [("out", PRINTS_ONLY, None), ("plot", PRINTS_ONLY, None),
                                       ("snapshot", PRINTS_ONLY, "write_snapshot"),
                                       ("runs", PRINTS_ONLY, "write_snapshot"), ("runs", (), "export_runs"),
                                       ("timing", (), "time_iterations"), ("report", PRINTS_ONLY, None)],
    "benchmarks/minatar_experts.py": [("reference", ("no_write",), None)],
    "benchmarks/minatar_random.py": [("out", ("dry_run",), None)],
    "benchmarks/determinism.py": [("record", (), None)],
}
DEFAULT_WRITES = [("out", (), None), ("plot", (), None)]


def _rel(page: Path) -> str:
    return str(page.relative_to(ROOT))


# --------------------------------------------------------------------------- extraction


class Command:
    def __init__(self, page: Path, text: str, marked: set[str], fenced: bool):
        self.page, self.text, self.marked, self.fenced = page, text, marked, fenced

    def __repr__(self) -> str:
        return f"{_rel(self.page)}: {self.text}"


def _blocks(text: str):
    """(language, body) of every fenced code block."""
    for m in re.finditer(r"^ *```(\w*)[^\n]*\n(.*?)^ *```", text, re.S | re.M):
        yield m.group(1), m.group(2)


def _split(line: str) -> list[str]:
    """One shell line into its simple commands (``&&``, ``||``, ``;``, ``|``)."""
    parts, cur, quote = [], "", None
    i = 0
    while i < len(line):
        c = line[i]
        if quote:
            quote = None if c == quote else quote
            cur += c
        elif c in "'\"":
            quote = c
            cur += c
        elif line.startswith(("&&", "||"), i):
            parts.append(cur)
            cur, i = "", i + 2
            continue
        elif c in ";|":
            parts.append(cur)
            cur = ""
        else:
            cur += c
        i += 1
    return [p.strip() for p in parts + [cur] if p.strip()]


def _strip_comment(line: str) -> str:
    """A line without its trailing ``# comment`` (outside quotes)."""
    quote = None
    for i, c in enumerate(line):
        if quote:
            quote = None if c == quote else quote
        elif c in "'\"":
            quote = c
        elif c == "#" and (i == 0 or line[i - 1].isspace()):
            return line[:i].rstrip()
    return line


def commands(page: Path) -> list[Command]:
    text = page.read_text()
    out = []
    for lang, body in _blocks(text):
        if lang not in ("bash", "sh", "shell"):
            continue
        marked: set[str] = set()
        for line in body.replace("\\\n", " ").split("\n"):
            stripped = line.strip()
            m = re.match(r"#\s*reproduces:\s*(.*)", stripped)
            if m:
                marked |= set(m.group(1).split())
                continue
            line = _strip_comment(stripped)
            if not line:
                continue
            for part in _split(line):
                out.append(Command(page, part, marked, fenced=True))
            marked = set()
    prose = re.sub(r"^ *```.*?^ *```", "", text, flags=re.S | re.M)
    for m in re.finditer(r"`([^`]+)`", prose):
        span = " ".join(m.group(1).split())
        if COMMAND_START.match(span) and " " in span:
            out.extend(Command(page, part, set(), fenced=False) for part in _split(span))
    return out


# docs/results/files.md quotes each result file's recorded command as it was run: a record,
# not an instruction, so its commands are not checked (its paths are).
RECORDS = {ROOT / "docs" / "results" / "files.md"}
ALL = [c for page in PAGES if page not in RECORDS for c in commands(page)]


def _tokens(cmd: Command) -> list[str]:
    tokens = shlex.split(cmd.text)
    while tokens and re.match(r"^[A-Z_][A-Z0-9_]*=", tokens[0]):  # VAR=value prefixes
        tokens.pop(0)
    return tokens


def _program(tokens: list[str]) -> tuple[str, str, list[str]] | None:
    """("module", "byot_ray.x", args) or ("script", "benchmarks/x.py", args)."""
    if tokens and re.fullmatch(r"(\.venv/bin/)?python3?", tokens[0]):
        if len(tokens) > 2 and tokens[1] == "-m" and tokens[2].startswith("byot_ray"):
            return "module", tokens[2], tokens[3:]
        if len(tokens) > 1 and tokens[1].startswith("benchmarks/") and tokens[1].endswith(".py"):
            return "script", tokens[1], tokens[2:]
    return None


# --------------------------------------------------------------------------- parsers


class _Parsed(Exception):
    pass


@lru_cache(maxsize=None)
def parser_of(kind: str, target: str) -> argparse.ArgumentParser | None:
    """The program's own parser: run it as __main__ until it parses its arguments (None for a
    program that parses none: it takes no options)."""
    captured = []
    original = argparse.ArgumentParser.parse_known_args

    def capture(self, args=None, namespace=None):
        captured.append(self)
        raise _Parsed

    argv = sys.argv[:]
    argparse.ArgumentParser.parse_known_args = capture
    sys.argv = [target]
    try:
        if kind == "module":
            runpy.run_module(target, run_name="__main__", alter_sys=False)
        else:
            runpy.run_path(str(ROOT / target), run_name="__main__")
    except _Parsed:
        pass
    finally:
        argparse.ArgumentParser.parse_known_args = original
        sys.argv = argv
    return captured[0] if captured else None


def _parse(parser: argparse.ArgumentParser, args: list[str]) -> argparse.Namespace:
    def error(message):
        raise ValueError(message)

    parsers = [parser] + [sub for a in parser._actions if isinstance(a, argparse._SubParsersAction)
                          for sub in a.choices.values()]
    saved = [(p, p.error, p.allow_abbrev) for p in parsers]
    try:
        for p in parsers:
            p.error, p.allow_abbrev = error, False
        return parser.parse_args(args)
    finally:
        for p, e, abbrev in saved:
            p.error, p.allow_abbrev = e, abbrev


def _given(args: list[str], parser: argparse.ArgumentParser, dest: str) -> bool:
    flags = {s for a in parser._actions if a.dest == dest for s in a.option_strings}
    return any(a.split("=")[0] in flags for a in args)


def _placeholder(value: str) -> bool:
    return "<" in value or "..." in value or "{" in value and "}" not in value


# --------------------------------------------------------------------------- the checks


def _fail(problems: list[str]) -> None:
    assert not problems, "\n".join(problems)


def test_commands_run_without_activating_anything(cmds=None):
    problems = []
    for c in ALL if cmds is None else cmds:
        tokens = _tokens(c)
        if not tokens:
            continue
        if tokens[0] in ("ray",) and "submit" in tokens and "--" in tokens:
            continue  # the part after -- runs in the cluster's interpreter
        if re.fullmatch(r"python3?|pip3?|pytest|mkdocs|mlflow", tokens[0]):
            problems.append(f"{c!r}: call .venv/bin/{tokens[0]} (nothing activates .venv)")
    _fail(problems)


def test_documented_programs_accept_the_flags_shown(cmds=None):
    from byot_ray.config import key_reference, load_config, parse_override

    problems = []
    for c in ALL if cmds is None else cmds:
        prog = _program(_tokens(c))
        if prog is None:
            continue
        kind, target, args = prog
        if kind == "script" and not (ROOT / target).exists():
            problems.append(f"{c!r}: no such script")
            continue
        if kind == "module" and importlib.util.find_spec(target) is None:
            problems.append(f"{c!r}: no such module")
            continue
        parser = parser_of(kind, target)
        if parser is None:
            if args:
                problems.append(f"{c!r}: {target} takes no arguments")
            continue
        try:
            ns = _parse(parser, [a for a in args if a != "..."])
        except (ValueError, SystemExit) as e:
            # inline code may name a program with some of its options, not a whole invocation
            if not (not c.fenced and "arguments are required" in str(e)):
                problems.append(f"{c!r}: {e}")
            continue
        if target == "byot_ray.main":
            overrides = [o for o in ns.overrides if not _placeholder(o)]
            try:
                if len(overrides) == len(ns.overrides):
                    load_config(ROOT / ns.config if ns.config else None, overrides)
                else:  # a placeholder value: its key must exist, the rest must parse
                    known = {k.key for k in key_reference()}
                    for o in ns.overrides:
                        if parse_override(o)[0] not in known:
                            raise ValueError(f"unknown key {parse_override(o)[0]!r}")
            except Exception as e:  # noqa: BLE001 - any refusal is a broken command
                problems.append(f"{c!r}: the config does not load: {e}")
    _fail(problems)


def test_no_documented_command_overwrites_a_committed_file_unmarked(cmds=None):
    tracked = set(subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True).stdout.split())
    problems = []
    for c in ALL if cmds is None else cmds:
        prog = _program(_tokens(c))
        if prog is None or prog[0] != "script":
            continue
        _, target, args = prog
        parser = parser_of("script", target)
        try:
            ns = _parse(parser, [a for a in args if a != "..."])
        except (ValueError, SystemExit):
            continue  # a command that does not parse fails the flags test
        for dest, unless, only in WRITES.get(target, DEFAULT_WRITES):
            value = getattr(ns, dest, None)
            if value is None or any(getattr(ns, u) for u in unless) or (only and not getattr(ns, only)):
                continue
            path = Path(str(value)).expanduser()
            rel = str(path.resolve().relative_to(ROOT)) if path.resolve().is_relative_to(ROOT) else None
            committed = rel in tracked or any(t.startswith(f"{rel}/") for t in tracked)  # a file, or a folder of them
            if rel is not None and committed and rel not in c.marked:
                how = "explicitly" if _given(args, parser, dest) else "by its default"
                problems.append(f"{c!r}: writes the committed {rel} ({how}) without a '# reproduces: {rel}' line")
    _fail(problems)


def test_the_committed_file_check_knows_folders_and_marks():
    """Known answer: writing a report into a committed folder needs its mark; a /tmp one does not."""
    cmd = (".venv/bin/python benchmarks/learning_minatar.py --from-cache --out /tmp/x.json --plot /tmp/x.png "
           "--report docs/figures/learning_minatar_report")
    with pytest.raises(AssertionError, match="writes the committed docs/figures/learning_minatar_report"):
        test_no_documented_command_overwrites_a_committed_file_unmarked([Command(ROOT / "README.md", cmd, set(), True)])
    marked = {"docs/figures/learning_minatar_report"}
    test_no_documented_command_overwrites_a_committed_file_unmarked([Command(ROOT / "README.md", cmd, marked, True)])
    to_tmp = cmd.replace("docs/figures/learning_minatar_report", "/tmp/report")
    test_no_documented_command_overwrites_a_committed_file_unmarked([Command(ROOT / "README.md", to_tmp, set(), True)])


def test_every_seeds_flag_is_a_list():
    problems = []
    for script in sorted((ROOT / "benchmarks").glob("*.py")):
        parser = parser_of("script", str(script.relative_to(ROOT)))
        for a in parser._actions if parser else []:
            if "--seeds" in a.option_strings and a.nargs not in ("+", "*"):
                problems.append(f"{script.name}: --seeds takes nargs={a.nargs!r}, not a list")
    _fail(problems)


def test_make_targets_exist_and_phony_is_honest():
    makefile = (ROOT / "Makefile").read_text()
    targets = set(re.findall(r"^([a-z][\w-]*):", makefile, re.M))
    phony = set(re.search(r"^\.PHONY:(.*)$", makefile, re.M).group(1).split())
    assert phony == targets, f".PHONY {sorted(phony)} against the targets {sorted(targets)}"
    problems = [f"{c!r}: no make target {t[1]!r}" for c in ALL
                for t in [_tokens(c)] if t[:1] == ["make"] and len(t) > 1 and "=" not in t[1] and t[1] not in targets]
    _fail(problems)


def _expand(token: str) -> list[str]:
    m = re.search(r"\{([^{}]*,[^{}]*)\}", token)
    if not m:
        return [token]
    return [x for alt in m.group(1).split(",") for x in _expand(token[:m.start()] + alt + token[m.end():])]


def repository_paths(page: Path) -> list[str]:
    """Paths of this repository a page names: in code, commands and relative links."""
    text = page.read_text()
    prose = re.sub(r"^ *```.*?^ *```", "", text, flags=re.S | re.M)
    found = set()
    for span in re.findall(r"`([^`]+)`", prose) + [b for _, b in _blocks(text)]:
        for word in re.split(r"[\s'\"=()]+", span):
            for token in (t for w in _expand(word) for t in w.split(",")):
                token = token.rstrip(".:;")
                if token.startswith(TOP_FILES) or token.split("/")[0] in TOP and "/" in token:
                    found.add(token)
    for target in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", text):
        if not re.match(r"\w+:", target):
            found.add(str((page.parent / target).resolve().relative_to(ROOT)) if (page.parent / target).resolve().is_relative_to(ROOT) else target)
    return sorted(found)


# Paths in other repositories that a page names (the published results it cites).
EXTERNAL = {"docs/minatar_published.md": {"docs/lcurves.png", "notebooks/visualize_lcurves.ipynb"}}


def test_every_repository_path_named_exists():
    problems = []
    for page in PAGES:
        if page in RECORDS:
            continue
        for path in repository_paths(page):
            if "<" in path or path.endswith("/...") or path in EXTERNAL.get(_rel(page), ()):
                continue
            name, _, test = path.partition("::")
            name = name.rstrip("/")
            hits = glob.glob(str(ROOT / name)) if "*" in name else [str(ROOT / name)] if (ROOT / name).exists() else []
            if not hits:
                problems.append(f"{_rel(page)}: {path} does not exist")
            elif test and not re.search(rf"def {re.escape(test)}\b", (ROOT / name).read_text()):
                problems.append(f"{_rel(page)}: {name} has no {test}")
    _fail(problems)


# --------------------------------------------------------------------------- pages


def test_readme_is_an_overview():
    lines = (ROOT / "README.md").read_text().splitlines()
    assert len(lines) <= 200, f"README.md has {len(lines)} lines"


def test_pages_do_not_talk_about_the_project_s_machinery():
    problems = []
    for page in PAGES:
        for n, line in enumerate(page.read_text().splitlines(), 1):
            m = (re.search(r"\b(issue[ -]\d+|the issue's|the brief|(this|earlier) session)\b", line, re.I)
                 or re.search(r"\bSPEC\b|shared/SPEC", line))
            if m:
                problems.append(f"{_rel(page)}:{n}: {m.group(0)!r}")
    _fail(problems)


def test_configuration_reference_is_current():
    from byot_ray import config_docs

    assert config_docs.PAGE.read_text() == config_docs.render(), \
        "docs/reference/configuration.md is stale: run .venv/bin/python -m byot_ray.config_docs"


def test_results_index_is_current_and_every_result_file_is_cited():
    index = runpy.run_path(str(ROOT / "scripts" / "results_index.py"))
    assert index["PAGE"].read_text() == index["render"](), \
        "docs/results/files.md is stale: run .venv/bin/python scripts/results_index.py"
    uncited = [f for f in index["result_files"]() if not index["citing_pages"](f)]
    assert not uncited, f"result files no page cites: {uncited}"


def test_superseded_results_are_quoted_only_on_the_history_page():
    index = runpy.run_path(str(ROOT / "scripts" / "results_index.py"))
    problems = [f"{f}: cited by {p}" for f in index["result_files"]() if index["status"](f)[0] == "superseded"
                for p in index["citing_pages"](f) if p != "docs/results/history.md"]
    _fail(problems)


@pytest.mark.subprocess
@pytest.mark.timeout(300)
def test_the_site_builds_strictly(tmp_path):
    out = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(tmp_path / "site")],
                         cwd=ROOT, capture_output=True, text=True, env={"NO_MKDOCS_2_WARNING": "1", "PATH": ""})
    assert out.returncode == 0, out.stderr[-4000:]
    assert (tmp_path / "site" / "reference" / "configuration" / "index.html").exists()
    # the results pages show the committed figures: copied in, the page's link pointing at them
    assert (tmp_path / "site" / "benchmarks" / "results" / "learning_minatar.png").exists()
    page = (tmp_path / "site" / "results" / "learning" / "index.html").read_text()
    assert 'src="../../benchmarks/results/learning_minatar.png"' in page


def test_the_site_moves_result_figure_links_to_where_it_puts_them():
    hooks = runpy.run_path(str(ROOT / "scripts" / "mkdocs_hooks.py"))
    site_link = hooks["site_link"]
    # on disk docs/results/x.md -> ../../benchmarks/results/..., on the site one level less
    assert site_link("results/learning.md", "../../benchmarks/results/a.png") == "../benchmarks/results/a.png"
    assert site_link("results/learning.md", "../../benchmarks/results/r/b.png") == "../benchmarks/results/r/b.png"
    assert site_link("index.md", "../benchmarks/results/a.png") == "benchmarks/results/a.png"
    assert site_link("results/learning.md", "../figures/c.png") == "../figures/c.png"  # inside docs/: as it is
    md = "![x](../../benchmarks/results/a.png) and ![y](figures/c.png)"
    page = type("P", (), {"file": type("F", (), {"src_uri": "results/learning.md"})()})()
    assert hooks["on_page_markdown"](md, page, {}, None) == "![x](../benchmarks/results/a.png) and ![y](figures/c.png)"
