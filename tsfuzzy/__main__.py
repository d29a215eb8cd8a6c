"""``tsfuzzy``: the whole toolchain as one command, each stage a subcommand.

``pip install .`` installs it as the console command ``tsfuzzy``; ``python -m tsfuzzy`` is the same
(in a checkout: ``PYTHONPATH=. .venv/bin/python -m tsfuzzy``). Every stage subcommand hands its
arguments unchanged to the stage's own command line (``main(argv)`` of ``<stage>/__main__.py``; its
``--help`` is the stage's, with the equivalent ``python -m`` name) and returns the stage's exit code:
0 ok, 2 bad model file or option, 3 design infeasible or certificate failed, 4 code generation or
compilation failed (1: ``check`` / ``compare`` found a difference).

Commands
--------
model MODEL [--out DIR]                 python -m modelgen build: DIR/model.json, model.md, model.tex
check MODEL                             python -m modelgen check: the symbolic derivation checks
compare MODEL HAND.py                   python -m modelgen compare
design MODEL_JSON --out DIR [--set K=V] python -m lmi: DIR/design.json
code DESIGN_JSON [--out DIR] [...]      python -m codegen: the C folder
harness DESIGN_JSON [...]               python -m harness: report.json beside design.json
experiment DESIGN_JSON [...]            python -m experiment: REPORT.md beside design.json
validate MODEL [--set-design K=V] [...] every key of the model file, by every stage's own parser; writes nothing
pipeline MODEL [--out DIR] [...]        validate, then every stage in order into DIR/build/<name>/, DIR/generated/<name>/
models [list | path NAME | copy NAME... [--to DIR] [--force]]
                                        the example models shipped with the package

This module is the one part of :mod:`tsfuzzy` that imports stages, and only inside functions, when
its subcommand runs (``tests/test_layout.py`` checks it): the stages import :mod:`tsfuzzy`, so the
plumbing must not import them when a stage starts.
"""
from __future__ import annotations

import shlex
import sys
import time
from pathlib import Path
from typing import Callable, Sequence

from .cli import Parser, run, say
from .errors import ModelError, ToolchainError
from .examples import MODEL_SUFFIXES, companions, description_of, models_dir, shipped_models
from .fileio import atomic_write_text

DISTRIBUTION = "tsfuzzy-codegen"
STAGE_ORDER = ("model", "design", "code", "harness", "experiment")


# --------------------------------------------------------------------------------------------------
# the stages' own command lines, imported when their subcommand runs
def _modelgen(argv: Sequence[str]) -> int:
    from modelgen.__main__ import main
    return main(list(argv))


def _lmi(argv: Sequence[str]) -> int:
    from lmi.__main__ import main
    return main(list(argv))


def _codegen(argv: Sequence[str]) -> int:
    from codegen.__main__ import main
    return main(list(argv))


def _harness(argv: Sequence[str]) -> int:
    from harness.__main__ import main
    return main(list(argv))


def _experiment(argv: Sequence[str]) -> int:
    from experiment.__main__ import main
    return main(list(argv))


# subcommand -> (stage main, arguments put in front, the equivalent `python -m` command)
FORWARD: dict[str, tuple[Callable[[Sequence[str]], int], tuple[str, ...], str]] = {
    "model": (_modelgen, ("build",), "python -m modelgen build"),
    "check": (_modelgen, ("check",), "python -m modelgen check"),
    "compare": (_modelgen, ("compare",), "python -m modelgen compare"),
    "design": (_lmi, (), "python -m lmi"),
    "code": (_codegen, (), "python -m codegen"),
    "harness": (_harness, (), "python -m harness"),
    "experiment": (_experiment, (), "python -m experiment"),
}


def _forward(cmd: str, argv: Sequence[str]) -> int:
    fn, prefix, _ = FORWARD[cmd]
    return int(fn([*prefix, *argv]) or 0)


# --------------------------------------------------------------------------------------------------
# the example models shipped with the package
def _find_model(name: str) -> Path:
    models = shipped_models()
    key = Path(name).stem if Path(name).suffix in MODEL_SUFFIXES else name
    if key not in models:
        raise ModelError(f"no shipped example {name!r} (shipped: {', '.join(models)})", where="tsfuzzy models")
    return models[key]


def cmd_models(argv: Sequence[str]) -> int:
    ap = Parser(prog="tsfuzzy models", description="The example models shipped with the package.")
    sub = ap.add_subparsers(dest="action")
    sub.add_parser("list", help="list the shipped examples (the default)")
    p = sub.add_parser("path", help="print the path of a shipped example")
    p.add_argument("name", help="model name, e.g. two_link (or its file name)")
    c = sub.add_parser("copy", help="copy shipped examples into a folder, to run or edit them")
    c.add_argument("names", nargs="+", metavar="NAME")
    c.add_argument("--to", default=".", help="destination folder (default: the current one)")
    c.add_argument("--force", action="store_true", help="overwrite an existing file")
    args = ap.parse_args(list(argv))
    if args.action in (None, "list"):
        models = shipped_models()
        width = max((len(p.name) for p in models.values()), default=0)
        for p in models.values():
            say(f"{p.name:<{width}}  {description_of(p)}")
        say(f"({len(models)} example(s) in {models_dir()}; `tsfuzzy models copy NAME` copies one here)")
        return 0
    if args.action == "path":
        print(_find_model(args.name))
        return 0
    dest = Path(args.to)
    # each model with the files it names (a URDF), at the same place relative to it
    files = []
    for src in (_find_model(n) for n in args.names):
        files += [(src, dest / src.name)] + [(extra, dest / extra.relative_to(src.parent))
                                            for extra in companions(src)]
    for _, target in files:
        if target.exists() and not args.force:
            raise ModelError("exists; not overwritten (--force to replace it)", where=str(target))
    for src, target in files:
        target.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(target, src.read_text(encoding="utf-8"))
        say(f"tsfuzzy models: wrote {target}")
    return 0


# --------------------------------------------------------------------------------------------------
# every error of the model file before any work
def _built(spec) -> dict:
    """The whole model.json, derived in memory (modelgen's build: ~2.5 s for two links)."""
    from modelgen.model import build, to_json
    return to_json(build(spec))


def _stage_checks(design: dict, set_design: dict, set_scenario: dict) -> list[tuple[str, Callable[[], object]]]:
    """Every stage's parser of the model file's tables, as (what, check) in stage order."""
    import json

    from codegen.functions import baseline_options
    from codegen.reference import reference_function
    from harness.run import preset, scenario_with
    from lmi.options import parse_design, set_arguments
    from tsfuzzy.cli import merge

    file = str(design["model_file"])
    scenario = design.get("scenario") or {}

    def with_scenario(over: dict) -> dict:
        raw = json.loads(json.dumps(scenario))  # as harness.run.scenario_with merges it
        return {**design, "scenario": merge(raw, over)}

    def scenario_keys():  # [scenario] and [scenario.sensing] (harness.scenario.parse_scenario)
        scenario_with(design, set_scenario)

    def presets():  # every [scenario.presets.<name>], as harness --preset and the experiment apply them
        names = scenario.get("presets") or {}
        for name in (names if isinstance(names, dict) else [None]):
            try:
                over = merge(preset(design, name), set_scenario)
                scenario_with(design, over)
                baseline_options(with_scenario(over))
            except ModelError as exc:
                if name is None or f"[scenario.presets.{name}]" in str(exc.where):
                    raise
                # the stage names the key of the merged table; say which preset it came with
                raise ModelError(f"{str(exc)[len(exc.where or '') + 2:]} (with [scenario.presets.{name}] "
                                 f"applied over [scenario])", where=exc.where) from None

    def baselines():  # [scenario.baselines] (the gains codegen compiles and the harness runs)
        baseline_options(with_scenario(set_scenario))

    def reference():  # [scenario.reference], the path's reachability included (codegen's reference)
        reference_function(design)  # reads name, n, params and [scenario] only (reference_inputs)

    def design_keys():  # [design]: the method, its keys and every rule between them (lmi.options)
        opts = parse_design({**(design.get("design") or {}), **set_design}, scenario, int(design["n"]), file=file,
                            **set_arguments(design))
        for note in opts.deprecations:
            print(f"warning: {file}: {note}", file=sys.stderr, flush=True)

    def uncertainty():  # [uncertainty]: the set of plants and chains (modelgen.uncertainty)
        from modelgen.uncertainty import parse_uncertainty
        from tsfuzzy.defaults import DEFAULT_DT

        raw = design.get("uncertainty") or {}
        if "vertices" in raw:
            return  # the whole model.json (build=True): modelgen resolved and checked the table already
        dt = scenario.get("dt", DEFAULT_DT) if isinstance(scenario, dict) else DEFAULT_DT
        parse_uncertainty(raw, design["dynamics"]["params"],
                          dt=float(dt) if isinstance(dt, (int, float)) and not isinstance(dt, bool) and dt > 0 else DEFAULT_DT,
                          file=file, n=int(design["n"]) if isinstance(design.get("n"), int) else None)

    return [
        ("[design]", design_keys),
        ("[uncertainty]", uncertainty),
        ("[scenario]", scenario_keys),
        ("[scenario.baselines]", baselines),
        ("[scenario.reference]", reference),
        ("[scenario.presets]", presets),
    ]


def validate(model: str | Path, *, set_design: Sequence[str] = (), set_scenario: Sequence[str] = (),
             build: bool = False) -> list[ModelError]:
    """Every key of a model file checked by the stage that reads it, before any work.

    Loads the file (:func:`modelgen.spec.load_model`: every model-file field of modelgen) and runs
    the parsers of the later stages on its tables: lmi's ``[design]``
    (:func:`lmi.options.parse_design`), the harness's ``[scenario]`` with ``[scenario.sensing]`` and
    every ``[scenario.presets.<name>]`` (:func:`harness.run.scenario_with`, :func:`harness.run.preset`),
    codegen's ``[scenario.baselines]`` and ``[scenario.reference]`` with the path's reachability
    (:func:`codegen.functions.baseline_options` and the reference builder). ``--set`` overrides are
    checked as the stages will apply them. Nothing is solved, derived or written: the parsers see the
    part of model.json the file alone gives (:func:`modelgen.model.file_part`); with ``build=True``, or should a
    parser need more, the whole model.json is derived in memory (~2.5 s).

    Returns the errors (:class:`ModelError`, exit 2, each naming ``<file>: [section].key``), one per
    table at most: ``[design]``, ``[scenario]``, ``[scenario.baselines]``, ``[scenario.reference]``,
    then the presets (skipped when ``[scenario]`` or its baselines failed: each preset would repeat it).
    """
    from modelgen.spec import load_model
    from tsfuzzy.cli import parse_overrides

    spec = load_model(model)  # a bad modelgen field stops here: the rest needs a readable file
    design_over = parse_overrides(set_design, "[design]")
    scenario_over = parse_overrides(set_scenario, "[scenario]")
    from modelgen.model import file_part

    design = _built(spec) if build else file_part(spec)
    errors: list[ModelError] = []
    failed: set[str] = set()
    for what, check in _stage_checks(design, design_over, scenario_over):
        if what == "[scenario.presets]" and failed & {"[scenario]", "[scenario.baselines]"}:
            continue  # each preset starts from [scenario]: its error would repeat in every preset
        try:
            check()
        except ModelError as exc:
            errors.append(exc)
            failed.add(what)
        except (AttributeError, KeyError, ToolchainError):
            if build:
                raise
            # a parser that needs more of the model than the file gives: derive it, then check again
            return validate(model, set_design=set_design, set_scenario=set_scenario, build=True)
    if failed & {"[scenario]", "[scenario.presets]"}:
        # [design].implemented_loop = "<preset>" reads that preset's sensing: the harness's own error about
        # it is the one to show, not the same value again through lmi's reading of it
        errors = [e for e in errors if "implemented_loop = " not in (e.where or "")]
    return errors


def cmd_validate(argv: Sequence[str]) -> int:
    ap = Parser(prog="tsfuzzy validate",
                description="Check every key of a model file with every stage's own parser, before any "
                            "work: modelgen's fields, [design], [scenario] with [scenario.sensing] and every "
                            "[scenario.presets.<name>], [scenario.baselines] and [scenario.reference] "
                            "(the path's reachability included). Writes nothing; exit 2 on any error.")
    ap.add_argument("model", help="model file (.toml or .py)")
    ap.add_argument("--set-design", action="append", default=[], metavar="KEY=VALUE",
                    help="check a [design] override as the lmi stage will apply it (repeatable)")
    ap.add_argument("--set-scenario", action="append", default=[], metavar="KEY=VALUE",
                    help="check a [scenario] override as the harness and the experiment will (repeatable)")
    ap.add_argument("--quiet", action="store_true", help="print nothing on success")
    args = ap.parse_args(list(argv))
    t0 = time.perf_counter()
    errors = validate(args.model, set_design=args.set_design, set_scenario=args.set_scenario)
    if errors:
        for exc in errors[:-1]:  # run() prints the last one, as for every other error
            print(f"error: {exc}", file=sys.stderr, flush=True)
        raise errors[-1]
    if not args.quiet:
        say(f"tsfuzzy validate: {args.model}: every key valid ([design], [uncertainty], [scenario], sensing, presets, "
            f"baselines, reference) in {time.perf_counter() - t0:.2f} s")
    return 0


# --------------------------------------------------------------------------------------------------
# the whole pipeline
def pipeline_steps(model: str, out: str | Path, *, set_design: Sequence[str] = (),
                   set_scenario: Sequence[str] = (), runs: int | None = None, seed: int | None = None,
                   workers: int | None = None, stop_after: str = "experiment") -> list[tuple[str, list[str]]]:
    """The stage commands ``tsfuzzy pipeline`` runs: ``[(subcommand, argv), ...]``, in order.

    ``<name>`` is the model file's stem (a model's ``name`` must equal it); outputs go to
    ``OUT/build/<name>/`` and ``OUT/generated/<name>/``, the layout of ``make pipeline``.
    """
    name = Path(model).stem
    build = str(Path(out) / "build" / name)
    gen = str(Path(out) / "generated" / name)
    design = str(Path(build) / "design.json")
    scen = [a for kv in set_scenario for a in ("--set", kv)]
    extra = [*(["--runs", str(runs)] if runs is not None else []),
             *(["--seed", str(seed)] if seed is not None else []),
             *(["--workers", str(workers)] if workers is not None else [])]
    steps = [
        ("model", [model, "--out", build]),
        ("design", [str(Path(build) / "model.json"), "--out", build,
                    *[a for kv in set_design for a in ("--set", kv)]]),
        ("code", [design, "--out", gen]),
        ("harness", [design, "--generated", gen, *scen]),
        ("experiment", [design, "--generated", gen, *scen, *extra]),
    ]
    return steps[:STAGE_ORDER.index(stop_after) + 1]


def cmd_pipeline(argv: Sequence[str]) -> int:
    """``tsfuzzy pipeline``: validate, then every stage in a staging copy (:mod:`tsfuzzy.staging`).

    All or nothing: the stages run in ``OUT/build/.<name>.staging/`` (a copy of ``OUT/build/<name>/``
    and ``OUT/generated/<name>/``, with the same relative paths), and both folders are swapped into
    place only when every stage run succeeded. A failed stage leaves them as they were and returns its
    exit code; ``--stop-after`` swaps in what the stages up to it made.
    """
    import os

    from .staging import Staging

    ap = Parser(prog="tsfuzzy pipeline",
                description="Run every stage in order: OUT/build/<name>/ (model.json, design.json, "
                            "report.json, REPORT.md, ...) and OUT/generated/<name>/ (the C), replaced "
                            "together only when every stage succeeds (a failed stage leaves them as they were).")
    ap.add_argument("model", help="model file (.toml or .py); `tsfuzzy models copy NAME` gives a shipped example")
    ap.add_argument("--out", default=".", help="output root (default: the current folder, as `make pipeline`)")
    ap.add_argument("--set-design", action="append", default=[], metavar="KEY=VALUE",
                    help="override a [design] key for the lmi stage (TOML value; repeatable)")
    ap.add_argument("--set-scenario", action="append", default=[], metavar="KEY=VALUE",
                    help="override a [scenario] key for the harness and the experiment (repeatable)")
    ap.add_argument("--runs", type=int, help="Monte Carlo runs of the experiment (default 200; 0 skips them)")
    ap.add_argument("--seed", type=int, help="Monte Carlo seed (default 0)")
    ap.add_argument("--workers", type=int, help="harness processes of the experiment (default 2)")
    ap.add_argument("--stop-after", choices=STAGE_ORDER, default="experiment",
                    help="last stage to run (default: experiment, the whole pipeline)")
    args = ap.parse_args(list(argv))
    model = Path(args.model)
    if not model.is_file():
        hint = ("; give the path of a .toml or .py model file" if model.exists() else
                "; check the path (it is relative to the current folder)")
        if model.suffix in ("", *MODEL_SUFFIXES) and model.parent == Path("."):
            try:
                if model.stem in shipped_models():
                    hint = f"; a shipped example has that name: `tsfuzzy models copy {model.stem}`"
            except ModelError:
                pass
        raise ModelError(f"no such model file{hint}", where=str(model))
    name = model.stem
    out = Path(args.out)
    t0 = time.perf_counter()
    # every error of the model file and the --set options before the first stage writes anything
    n_steps = STAGE_ORDER.index(args.stop_after) + 1
    say(f"tsfuzzy pipeline [0/{n_steps}] tsfuzzy validate {shlex.quote(args.model)}")
    cmd_validate([args.model, *[a for kv in args.set_design for a in ("--set-design", kv)],
                  *[a for kv in args.set_scenario for a in ("--set-scenario", kv)]])
    import signal
    import threading

    from .staging import terminate
    if threading.current_thread() is threading.main_thread():  # SIGTERM unwinds like Ctrl-C: staging removed
        signal.signal(signal.SIGTERM, terminate)
    with Staging(out, name, args.model) as st:
        # inside the staging root the stages see the layout of OUT: build/<name>/, generated/<name>/
        steps = pipeline_steps(st.model, ".", set_design=args.set_design, set_scenario=args.set_scenario,
                               runs=args.runs, seed=args.seed, workers=args.workers, stop_after=args.stop_after)
        say(f"tsfuzzy pipeline: staging in {st.dir}/ (the paths below are relative to it); "
            f"{out / 'build' / name}/ and {out / 'generated' / name}/ are replaced only if every stage succeeds")
        here = os.getcwd()
        os.chdir(st.dir)
        try:
            for i, (cmd, stage_argv) in enumerate(steps, 1):
                say(f"tsfuzzy pipeline [{i}/{len(steps)}] {FORWARD[cmd][2]} {shlex.join(stage_argv)}")
                try:
                    code = _forward(cmd, stage_argv)
                except ToolchainError:  # run() prints it and returns its exit code
                    print(f"tsfuzzy pipeline: stage {i}/{len(steps)} ({cmd}) failed; later stages not run; "
                          f"{out / 'build' / name}/ and {out / 'generated' / name}/ left as they were",
                          file=sys.stderr, flush=True)
                    raise
                if code != 0:  # a stage that returns (not raises) a failure: stop there with its code
                    say(f"tsfuzzy pipeline: {cmd} exited with {code}; later stages not run; "
                        f"{out / 'build' / name}/ and {out / 'generated' / name}/ left as they were")
                    return code
        finally:
            os.chdir(here)
        st.commit()
    say(f"tsfuzzy pipeline: {name} done in {time.perf_counter() - t0:.1f} s -> "
        f"{out / 'build' / name}/, {out / 'generated' / name}/")
    return 0


# --------------------------------------------------------------------------------------------------
def _version() -> str:
    from importlib import metadata
    try:
        return metadata.version(DISTRIBUTION)
    except metadata.PackageNotFoundError:
        return "(not installed: running from a checkout)"


def usage() -> str:
    lines = __doc__.split("Commands\n--------\n", 1)[1].split("\n\n", 1)[0]
    return ("usage: tsfuzzy COMMAND [ARGS...]   (tsfuzzy COMMAND --help for its options)\n\n"
            "commands:\n" + "\n".join(f"  {line}" for line in lines.splitlines()) +
            "\n\nExit codes: 0 ok, 2 bad model file or option, 3 design infeasible or certificate "
            "failed, 4 code generation or compilation failed.\n")


COMMANDS = (*FORWARD, "validate", "pipeline", "models")


def main(argv: Sequence[str]) -> int:
    argv = list(argv)
    if not argv:
        sys.stderr.write(usage())
        return 2
    cmd, rest = argv[0], argv[1:]
    if cmd in ("-h", "--help", "help"):
        sys.stdout.write(usage())
        return 0
    if cmd == "--version":
        print(f"tsfuzzy {_version()}")
        return 0
    if cmd in FORWARD:
        return _forward(cmd, rest)
    if cmd == "validate":
        return cmd_validate(rest)
    if cmd == "pipeline":
        return cmd_pipeline(rest)
    if cmd == "models":
        return cmd_models(rest)
    raise ModelError(f"unknown command {cmd!r} (commands: {', '.join(COMMANDS)}; tsfuzzy --help)",
                     where="command line")


def console() -> int:
    """The ``tsfuzzy`` console script (pyproject.toml): the exit code of the command, via :func:`run`."""
    return run(main)


if __name__ == "__main__":
    sys.exit(run(main))
