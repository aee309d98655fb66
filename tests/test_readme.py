"""The README is the front door: its commands, its Python example and its links must
stay true as the code changes; so must the "Reproduce" lines of docs/results/*.md.

Checked without running anything long: every ``broccoli-jax`` command line in them
names a real subcommand and only options that subcommand takes; every
``python -m experiments.NAME`` or ``scripts/*.py`` it runs exists and takes the options given;
every ``make`` target exists; every relative link points at a file in the repository;
and every ``bj.<name>(...)`` call in the Python example names an exported function
whose signature takes the keywords used.
"""

from __future__ import annotations

import ast
import inspect
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()
# The copied result tables: each says the command that made it.
RESULTS = {p.relative_to(ROOT): p.read_text() for p in sorted((ROOT / "docs/results").glob("*.md"))}

_FENCE = re.compile(r"```(\w*)\n(.*?)```", re.S)
_OPTION = re.compile(r"(?<![\w-])--[a-z][a-z0-9-]*")


def _blocks(lang: str, text: str | None = None) -> list[str]:
    return [body for kind, body in _FENCE.findall(README if text is None else text)
            if kind == lang]


def _commands(text: str | None = None) -> list[str]:
    """Every command written in the README: the lines of its bash blocks (continuation
    lines joined, comments dropped) and its inline code spans, whitespace collapsed."""
    text = README if text is None else text
    out = []
    for body in _blocks("bash", text):
        for line in body.replace("\\\n", " ").splitlines():
            line = line.split(" #")[0].split("# ")[0] if not line.lstrip().startswith("#") \
                else ""
            if line.strip():
                out.append(" ".join(line.split()))
    prose = _FENCE.sub("", text)
    out += [" ".join(span.split()) for span in re.findall(r"`([^`]+)`", prose, re.S)]
    return out


def _after(command: str, marker: str) -> list[str]:
    """The tokens after each occurrence of ``marker`` (a program), up to the next
    shell separator (a ``|`` between spaces: ``oes|fec`` lists alternatives)."""
    rest = []
    for part in re.split(r"\s+(?:&&|\|\||\|)\s+|;\s*", command):
        toks = part.split()
        for i, t in enumerate(toks):
            if t == marker or t.endswith("/" + marker):
                rest.append(toks[i + 1:])
    return rest


def _cli_invocations(text: str | None = None):
    found = []
    for c in _commands(text):
        for toks in _after(c, "broccoli-jax"):
            if toks and re.fullmatch(r"[a-z]+", toks[0]):
                found.append((toks[0], " ".join(toks)))
    return found


def test_the_readme_has_commands_to_check():
    # Guards the parsing below: a change of the README's format must not silently
    # leave every later test with nothing to look at.
    subs = {s for s, _ in _cli_invocations()}
    assert {"synth", "train", "detect", "evaluate", "track", "bench", "show"} <= subs
    assert len(_script_invocations()) >= 2
    assert _blocks("python")


def test_cli_commands_name_real_subcommands_and_options():
    from broccoli_jax.cli import build_parser

    parser = build_parser()
    (action,) = [a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction"]
    wrong = []
    for doc, body in [("README.md", README)] + list(RESULTS.items()):
        for sub, text in _cli_invocations(body):
            if sub not in action.choices:
                wrong.append(f"{doc}: `broccoli-jax {text}`: no subcommand {sub!r}")
                continue
            known = set(action.choices[sub]._option_string_actions)
            wrong += [f"{doc}: `broccoli-jax {text}`: {sub} takes no {o}"
                      for o in _OPTION.findall(text) if o not in known]
    assert not wrong, "\n".join(wrong)


def _script_invocations(texts=None) -> dict[str, set[str]]:
    """{experiments/x.py or scripts/x.py: options the documents pass to it}; an
    experiment runs as ``python -m experiments.x``, so ``experiments/x.py`` run as a
    file is reported as such."""
    runs: dict[str, set[str]] = {}
    pattern = (r"(?:^|\s|/)(?:-m\s+experiments\.([a-z0-9_]+)|((?:experiments|scripts)/[a-z0-9_]+\.py))"
               r"((?:\s+[^\s&|;]+)*)")
    for c in (c for t in (texts or [README]) for c in _commands(t)):
        for m in re.finditer(pattern, c):
            path = f"experiments/{m.group(1)}.py" if m.group(1) else m.group(2)
            if m.group(2) and m.group(2).startswith("experiments/"):
                path = f"{path} (as a file)"
            runs.setdefault(path, set()).update(_OPTION.findall(m.group(3)))
    return runs


def test_scripts_the_readme_runs_exist_and_take_its_options():
    runs = _script_invocations([README, *RESULTS.values()])
    as_files = sorted(p for p in runs if p.endswith("(as a file)"))
    assert not as_files, f"experiments run as `python -m experiments.NAME`, not as files: {as_files}"
    missing = [p for p in runs if not (ROOT / p).is_file()]
    assert not missing, f"README or docs/results run scripts that do not exist: {missing}"
    wrong = []
    for path, options in sorted(runs.items()):
        if not options:
            continue
        # --help only: argparse prints the options and exits before any work starts.
        how = (["-m", path[:-3].replace("/", ".")] if path.startswith("experiments/")
               else [str(ROOT / path)])
        r = subprocess.run([sys.executable, *how, "--help"], cwd=ROOT,
                           capture_output=True, text=True, timeout=300)
        assert r.returncode == 0, f"{path} --help failed:\n{r.stderr[-2000:]}"
        wrong += [f"{path}: no {o}" for o in sorted(options)
                  if not re.search(rf"(?<![\w-]){re.escape(o)}(?![\w-])", r.stdout)]
    assert not wrong, ("README or docs/results pass options these scripts do not take:\n"
                       + "\n".join(wrong))


def test_make_targets_exist():
    makefile = (ROOT / "Makefile").read_text()
    targets = set(re.findall(r"^([a-z][\w-]*):", makefile, re.M))
    used = {t for c in _commands() for toks in _after(c, "make") for t in toks[:1]
            if re.fullmatch(r"[a-z][\w-]*", t)}
    assert {"demo", "test"} <= used
    assert used <= targets, f"README uses make targets the Makefile lacks: {used - targets}"


def _local_links(text: str) -> list[str]:
    links = re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", text)
    return [p for p in links if not re.match(r"[a-z]+:", p)]


def test_relative_links_point_at_files():
    assert _local_links(README), "expected links to docs/results in the README"
    missing = sorted({f"README.md -> {p}" for p in _local_links(README) if not (ROOT / p).exists()})
    missing += sorted({f"{doc} -> {p}" for doc, body in RESULTS.items()
                       for p in _local_links(body) if not (ROOT / doc.parent / p).exists()})
    assert not missing, f"links to files that do not exist: {missing}"


def _python_calls():
    tree = ast.parse("\n".join(_blocks("python")))
    for node in ast.walk(tree):
        if (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
                and isinstance(node.func.value, ast.Name)
                and node.func.value.id in ("bj", "cnn")):
            yield node.func.value.id, node.func.attr, [k.arg for k in node.keywords if k.arg]


def test_python_example_calls_exist_with_those_keywords():
    import broccoli_jax as bj
    from broccoli_jax import cnn

    modules = {"bj": bj, "cnn": cnn}
    calls = list(_python_calls())
    assert len(calls) >= 10
    wrong = []
    for mod, name, keywords in calls:
        fn = getattr(modules[mod], name, None)
        if fn is None:
            wrong.append(f"{mod}.{name} does not exist")
            continue
        try:
            params = inspect.signature(fn).parameters
        except (TypeError, ValueError):
            continue
        if any(p.kind is p.VAR_KEYWORD for p in params.values()):
            continue
        wrong += [f"{mod}.{name} takes no keyword {k!r}" for k in keywords if k not in params]
    assert not wrong, "\n".join(wrong)


@pytest.mark.parametrize("text,expected", [
    ("`.venv/bin/broccoli-jax bench a.pcd\n  --methods shape`", [("bench", "bench a.pcd --methods shape")]),
    ("```bash\n.venv/bin/broccoli-jax train d --out m [--method oes|fec] \\\n"
     "    [--features vfh]  # note\n```",
     [("train", "train d --out m [--method oes|fec] [--features vfh]")]),
    ("`make demo && broccoli-jax synth --out d | head`", [("synth", "synth --out d")]),
])
def test_the_command_parser_reads_wrapped_and_continued_lines(monkeypatch, text, expected):
    monkeypatch.setattr(sys.modules[__name__], "README", text)
    assert _cli_invocations() == expected


# --- The results the README quotes are its reports' own figures --------------------


def _thesis():
    import importlib.util

    spec = importlib.util.spec_from_file_location("thesis", ROOT / "experiments" / "thesis.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _table_after(marker: str) -> list[list[str]]:
    """The rows (cells stripped) of the first markdown table after ``marker``."""
    text = README[README.index(marker):]
    rows, started = [], False
    for line in text.splitlines():
        if line.startswith("|"):
            started = True
            cells = [c.strip() for c in line.strip("|").split("|")]
            if not set("".join(cells)) <= set("-: "):
                rows.append(cells)
        elif started:
            break
    return rows[1:]  # without the header


def _pct(v: float) -> str:
    return f"{100 * v:.1f}"


def _json(name: str) -> dict:
    import json

    return json.loads((ROOT / "docs" / "results" / name).read_text())


def test_readme_results_equal_their_reports():
    t = _thesis()
    t32, points = _json("table_3_2.json"), _json("table_3_2_points.json")
    want = [[combo, " / ".join(_pct(t32[f"oes {combo}"][k]) for k in ("precision", "recall", "f1")),
             _pct(points[f"oes {combo}"]["f1"]),
             " / ".join(f"{v:.1f}" for v in t.TABLE_3_2[("oes", combo)])]
            for combo in ("UK v UK", "UK v Spain", "Spain v Spain", "Spain v UK")]
    assert _table_after("**Chapter 3, Table 3.2, OES**") == want
    oor = _json("out_of_range.json")
    want = [[f, *(_pct(oor[f][c]["f1"]) for c in ("SVM on VFH", "point classifier",
                                                 "shipped point classifier"))]
            for f in ("high", "low", "small", "large", "dense", "noisy", "tilted")]
    assert _table_after("**Past the thesis: fields outside the presets' ranges**") == want
    t4 = _json("table_4.json")
    want = [[p, _pct(t4[f"cnn {p} {p}"]["f1"]), _pct(t4[f"cnn {p} {p}"]["map"]),
             f"{t.TABLE_4_1[('cnn', p, p)]:.1f}"] for p in ("uk1", "uk2", "spain")]
    assert _table_after("**Chapter 4, the CNN**") == want
    t5 = _json("table_5_oes.json")
    want = [[p, _pct(t5[f"oes {p} v {p}"]["det"]["f1"]), _pct(t5[f"oes {p} v {p}"]["pf"]["f1"]),
             f"{t.TABLE_5[('oes', p, p)][1][2]:.1f}"] for p in ("uk1", "uk2", "spain")]
    assert _table_after("**Chapter 5, Table 5.1, OES tracked**") == want


def test_readme_is_a_guide_not_a_diary():
    assert len(README.splitlines()) <= 300
    assert not re.search(r"\b20\d\d-\d\d-\d\d\b", README), "dates belong in git"
    assert not re.search(r"\b[0-9a-f]{7,40}\b", README.replace("0.0", "")), "commit hashes"


# --- The tours run as written (the check tier) ---------------------------------------


def _run(args, cwd, timeout=900):
    r = subprocess.run(args, cwd=cwd, capture_output=True, text=True, timeout=timeout)
    assert r.returncode == 0, f"{args}:\n{r.stdout[-2000:]}\n{r.stderr[-3000:]}"
    return r.stdout


@pytest.mark.slow
def test_the_python_tour_runs_as_written():
    # The first block reads the real frame shipped in tests/data; run from the root.
    out = _run([sys.executable, "-c", _blocks("python")[0]], ROOT)
    assert out.split()[-1] == "0"  # the traces an edited value costs


@pytest.mark.slow
def test_the_command_line_tour_and_the_second_python_block_run(tmp_path, monkeypatch, capsys):
    """Every line of the command-line tour as written, in a fresh folder, then the second
    Python block on what it wrote. The first line runs as the installed ``broccoli-jax``
    program; the others through the same ``main`` in this process, so that the detector,
    tracker and CNN the lines share are traced once for the whole tour, not once per
    command."""
    from broccoli_jax.cli import main

    (tour,) = [b for b in _blocks("bash") if "broccoli-jax synth" in b]
    lines = [line.split("#")[0].split() for line in tour.replace("\\\n", " ").splitlines()]
    lines = [args for args in lines if args]
    assert all(Path(args[0]).name == "broccoli-jax" for args in lines)
    (tmp_path / "tests").symlink_to(ROOT / "tests")  # the real frame the tour reads
    _run([str(Path(sys.executable).parent / "broccoli-jax"), *lines[0][1:]], tmp_path)
    monkeypatch.chdir(tmp_path)
    said = {}  # what each line printed, by the line without the program
    for args in lines[1:]:
        assert main(args[1:]) == 0, " ".join(args)
        said[" ".join(args[1:])] = capsys.readouterr().out
    # `train` fits the default classifier, a point classifier, for the steps asked, and
    # it finds its own training heads; `detect` says which model it ran.
    from broccoli_jax.classify import PointNetModel
    from broccoli_jax.cnn import load_detector

    det = load_detector(tmp_path / "model.npz")
    assert isinstance(det.model, PointNetModel) and det.config.features == "points"
    assert det.model.meta["steps"] == 500 and det.model.meta["train_recall"] > 0.5
    (trained,) = [v for k, v in said.items() if k.startswith("train") and "model.npz" in k]
    (detected,) = [v for k, v in said.items() if k.startswith("detect")]
    assert "with a point classifier on" in trained
    assert "(model.npz, oes, a point classifier" in detected
    assert (tmp_path / "det" / "detections.jsonl").is_file()
    assert (tmp_path / "trk" / "tracks.jsonl").is_file()
    head = "import jax\nimport broccoli_jax as bj\n"  # the first block's imports
    exec(compile(head + _blocks("python")[1], "README.md (second Python block)", "exec"),
         {"__name__": "__readme__"})
    out = capsys.readouterr().out
    assert "precision" in out or "f1" in out
