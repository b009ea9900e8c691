"""The ``submap-slam`` command: ``demo`` and ``run``.

The help texts list the registries (methods, association modes, dataset kinds), so importing
this module imports those packages (numpy, scipy, networkx: about 1.7 s of CPU, nearly all of it
``scipy.stats``); matplotlib and gtsam load only inside the commands that use them.
Every user error (bad option, invalid parameter, unreadable file, existing output) ends with one
clear message and exit status 1 or 2, never a traceback. Every warning (a loader dropping
records, say) is one line ``warning: <message>`` on stderr, with or without ``--quiet``.
"""

from __future__ import annotations

import contextlib
import functools
import inspect
import sys
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import click
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from .association import ASSOCIATORS
from .datasets import DATASET_KINDS
from .estimators import ESTIMATORS

RESULT_COLUMNS = [
    ("method", "method", ""),
    ("association", "association", ""),
    ("ate", "ATE [m]", ".3f"),
    ("landmark_rmse", "landmark RMSE [m]", ".3f"),
    ("pose_nees", "pose NEES (χ²₃: 3)", ".2f"),
    ("landmarks", "landmarks", "d"),
    ("step_median_ms", "median step [ms]", ".3f"),
    ("total_time", "total [s]", ".2f"),
]


T = TypeVar("T")

MULTIROBOT = "multirobot"
"""The ``--method`` of multi-robot SLAM (not in ``ESTIMATORS``: it takes several robots' streams)."""


class _MethodChoice(click.Choice):
    """The registered estimators, listed, and :data:`MULTIROBOT`, accepted as well (named in
    the option's help: the listed choices are the registry's, as the tests of the CLI check)."""

    def convert(self, value, param, ctx):
        return MULTIROBOT if value == MULTIROBOT else super().convert(value, param, ctx)


def _problems(error: ValidationError) -> str:
    """``field.path: message; …`` of every problem pydantic found."""
    return "; ".join(f"{'.'.join(map(str, err['loc'])) or 'value'}: {err['msg']}" for err in error.errors())


def _validated(source: Path | None, table: str, validate: Callable[[], T]) -> T:
    """``validate()``, whose pydantic errors become one message naming the file and the table."""
    try:
        return validate()
    except ValidationError as e:
        where = f"{source}: invalid [{table}]" if source else f"invalid {table} configuration"
        raise click.ClickException(f"{where}: {_problems(e)}") from None


@contextlib.contextmanager
def _warnings_as_lines():
    """Show each warning as one line ``warning: <message>`` on stderr: no category, no source
    line (written through tqdm, so a progress bar is not broken). Python's filters still decide
    which warnings show: each once per place, deprecations not at all."""

    def show(message, category, filename, lineno, file=None, line=None):
        from tqdm import tqdm

        tqdm.write("warning: " + " ".join(str(message).splitlines()), file=sys.stderr)

    with warnings.catch_warnings():
        warnings.showwarning = show
        yield


def _user_errors(command):
    """Turn invalid input into a one-line ``Error: …`` instead of a traceback, and warnings
    into ``warning: …`` lines."""

    @functools.wraps(command)
    def wrapper(*args, **kwargs):
        try:
            with _warnings_as_lines():
                return command(*args, **kwargs)
        except ValidationError as e:
            raise click.ClickException(f"invalid configuration: {_problems(e)}") from None
        except (ValueError, OSError) as e:
            raise click.ClickException(str(e)) from None

    return wrapper


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="submap-slam")
def main() -> None:
    """Large-scale 2D landmark SLAM: plain EKF-SLAM, local submaps and GTSAM fusion."""


def _result_columns(dataset) -> list[tuple[str, str, str]]:
    """:data:`RESULT_COLUMNS`; without truth but with a position reference (raw Victoria Park's
    GPS), the error against the reference (``ate_reference``) in place of the ATE."""
    if dataset.truth is not None or dataset.reference is None:
        return RESULT_COLUMNS
    versus = ("ate_reference", f"ATE vs {dataset.reference.name.upper()} [m]", ".3f")
    return [versus if key == "ate" else (key, header, fmt) for key, header, fmt in RESULT_COLUMNS]


def _row(result, metrics: dict[str, float]) -> dict[str, Any]:
    return {
        "method": result.method,
        "association": result.association or "–",
        **metrics,
        "step_median_ms": 1e3 * metrics["step_median"],
    }


def _save_figure(fig, path: Path) -> None:
    fig.savefig(path, dpi=130)
    import matplotlib.pyplot as plt

    plt.close(fig)


@main.command()
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path), default=Path("submap-slam-demo"),
              show_default=True, help="Directory for the figure and the results table.")
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True, help="Simulator seed.")
@click.option("--overwrite", is_flag=True, help="Allow writing into a non-empty output directory.")
@click.option("--quiet", is_flag=True, help="No progress bars and no table; warnings and errors still go to stderr.")
@_user_errors
def demo(out_dir: Path, seed: int, overwrite: bool, quiet: bool) -> None:
    """Simulate the classic toolbox world, driven twice around, and compare the methods on it.

    Dead reckoning, the plain EKF and submap SLAM (12-landmark submaps fused by GTSAM, loops
    closed by CCDA), all with unknown association, and the batch optimum with the ids. No
    downloads. Prints a table (method, ATE, landmark RMSE, NEES, time) and writes demo.png:
    truth, odometry, and one panel per estimate (EKF, submaps, batch): path, map with 95% ellipses,
    submap frames and loop closures.
    """
    import matplotlib

    matplotlib.use("Agg")
    from .datasets import load_dataset
    from .evaluation import evaluate
    from .reporting import io
    from .reporting.plot import plot_results
    from .reporting.tables import markdown_table
    from .runner import run

    io.check_output_dir(out_dir, overwrite)
    dataset = load_dataset("sim:toolbox", seed, {"loops": 2})
    runs = [
        ("odometry", {}),
        ("ekf", {"association": {"mode": "nn"}}),
        ("submap", {"local": {"association": {"mode": "nn"}}, "closing": {"max_landmarks": 12}}),
        ("batch", {}),
    ]
    results = [run(method, dataset, config, progress=not quiet) for method, config in runs]
    rows = [_row(r, evaluate(r, dataset)) for r in results]
    table = markdown_table(rows, RESULT_COLUMNS)
    out = io.prepare_output_dir(out_dir, overwrite)
    (out / "results.md").write_text(table + "\n")
    io.write_json(out / "results.json", {"dataset": dataset.name, "seed": seed, "results": rows})
    fig = plot_results(dataset, results[1:], odometry=results[0].poses, title=dataset.name)  # name ends in -seedN
    _save_figure(fig, out / "demo.png")
    if not quiet:
        click.echo(f"{dataset.name}: {len(dataset.steps)} steps, {len(dataset.truth.landmarks)} landmarks, "
                   f"{dataset.num_observations} detections (seed {seed})\n")
        click.echo(table)
        click.echo(f"\nwrote {out / 'demo.png'}, {out / 'results.md'}, {out / 'results.json'}")


def _kind_usage(kind: str) -> str:
    """The usage line of a dataset kind: the first line of its function's docstring, else its name."""
    doc = inspect.getdoc(DATASET_KINDS[kind])
    return doc.splitlines()[0] if doc else kind


class RunTable(BaseModel):
    """The ``[run]`` table of a configuration file; a field left out defers to the command line
    or the default (``sim:toolbox``, ``ekf``, seed 0)."""

    model_config = ConfigDict(extra="forbid")

    dataset: str | None = None
    method: str | None = None
    seed: int | None = Field(None, ge=0)

    @field_validator("method")
    @classmethod
    def _registered(cls, method: str | None) -> str | None:
        if method is not None and method not in ESTIMATORS and method != MULTIROBOT:
            raise ValueError(f"unknown method {method!r}; choose one of: {', '.join(sorted(ESTIMATORS))}")
        return method


DATASET_KINDS_EPILOG = "\n".join(["\b", "Dataset kinds (--dataset KIND:ARG):", *(f"  {_kind_usage(k)}" for k in DATASET_KINDS)])


@main.command(name="run", epilog=DATASET_KINDS_EPILOG)
@click.option("--dataset", "dataset_spec", default=None, metavar="KIND:ARG",
              help="Dataset spec, of a kind listed below (default sim:toolbox, or [run].dataset of --config). "
                   "Another dataset than the config's drops its [dataset] table, with a warning.")
@click.option("--method", type=_MethodChoice(sorted(ESTIMATORS)), default=None,
              help="Estimator (default ekf, or [run].method of --config). Another method than the config's "
                   "drops its [estimator] table, with a warning: the method starts from its defaults. "
                   f"{MULTIROBOT!r} maps several robots in one frame: --dataset mrclam:DIR (no #N) or msim:default.")
@click.option("--association", type=click.Choice(list(ASSOCIATORS)), default=None,
              help="Association mode of the method (overrides the config file; default: the method's own).")
@click.option("--seed", type=click.IntRange(min=0), default=None, help="Simulator seed (default 0).")
@click.option("--config", "config_file", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="TOML/JSON file with [run], [dataset] and [estimator] tables.")
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path), required=True,
              help="Output directory (must be new or empty unless --overwrite).")
@click.option("--overwrite", is_flag=True, help="Allow writing into a non-empty output directory.")
@click.option("--no-plot", is_flag=True, help="Do not write map.png.")
@click.option("--quiet", is_flag=True, help="No progress bar and no table; warnings and errors still go to stderr.")
@_user_errors
def run_command(dataset_spec, method, association, seed, config_file, out_dir, overwrite, no_plot, quiet) -> None:
    """Run one method on one dataset and write its results.

    Writes trajectory.tum (TUM format, for evo), truth.tum (the true trajectory, when the
    dataset has one), reference.tum (positions of a GPS-like reference, when the dataset has
    one; heading written as 0, compare translations only), landmarks.csv, metrics.json (with
    "health", the divergence guard's verdict; a flagged run also prints one warning line),
    config.toml (the resolved configuration with absolute data paths, usable as --config from
    any directory) and map.png.
    """
    from .datasets import build_dataset, dataset_config
    from .estimators import estimator_class
    from .evaluation import evaluate
    from .reporting import io
    from .reporting.tables import markdown_table
    from .runner import run

    file_config = io.load_config(config_file) if config_file else {}
    unknown = set(file_config) - {"run", "dataset", "estimator"}
    if unknown:
        raise ValueError(f"{config_file}: unknown tables {sorted(unknown)}; expected [run], [dataset], [estimator]")
    settings = _validated(config_file, "run", lambda: RunTable.model_validate(file_config.get("run", {})))
    dataset_spec = dataset_spec or settings.dataset or "sim:toolbox"
    method = method or settings.method or "ekf"
    seed = next(s for s in (seed, settings.seed, 0) if s is not None)
    estimator_options = _table_for(config_file, file_config, "estimator", "method", settings.method, method,
                                   same=method == settings.method)
    dataset_options = _table_for(config_file, file_config, "dataset", "dataset", settings.dataset, dataset_spec,
                                 same=_same_dataset(dataset_spec, settings.dataset))
    if method == MULTIROBOT:
        _run_multirobot(dataset_spec, association, seed, config_file, estimator_options, dataset_options, out_dir,
                        overwrite, no_plot, quiet)
        return
    if association:
        estimator_options = _with_association(estimator_options, method, association)
    world = _validated(config_file, "dataset", lambda: dataset_config(dataset_spec, dataset_options))
    dataset_spec, world = _pinned(dataset_spec, world)
    estimator_config = _validated(config_file, "estimator",
                                  lambda: estimator_class(method).Config.model_validate(estimator_options))
    io.check_output_dir(out_dir, overwrite)  # before the long part; created once there is something to write
    dataset = build_dataset(world, seed)
    result = run(method, dataset, estimator_config, progress=not quiet)
    metrics = evaluate(result, dataset)
    out = io.prepare_output_dir(out_dir, overwrite)
    io.write_tum(out / "trajectory.tum", result.times, result.poses)
    if dataset.truth is not None:
        io.write_tum(out / "truth.tum", dataset.times, dataset.truth.poses)
    if dataset.reference is not None:
        io.write_positions_tum(out / "reference.tum", dataset.reference.times, dataset.reference.xy)
    io.write_landmarks_csv(out / "landmarks.csv", result.landmarks, result.landmark_truth_ids)
    io.write_json(out / "metrics.json", {"dataset": dataset.name, "method": method, **metrics,
                                         "health": result.diagnostics["health"],
                                         "diagnostics": _scalar_diagnostics(result.diagnostics)})
    io.write_toml(out / "config.toml", {"run": {"dataset": dataset_spec, "method": method, "seed": seed},
                                        "dataset": world.model_dump(mode="json", exclude={"kind", *SPEC_PATH_FIELDS}),
                                        "estimator": result.config})
    if not no_plot:
        import matplotlib

        matplotlib.use("Agg")
        from .reporting.plot import plot_results

        # the simulator's dataset names end in -seedN; a real dataset has no seed to show
        _save_figure(plot_results(dataset, [result], title=dataset.name), out / "map.png")
    if not quiet:
        click.echo(markdown_table([_row(result, metrics)], _result_columns(dataset)))
        click.echo(f"\nwrote {out}/")


def _run_multirobot(dataset_spec, association, seed, config_file, estimator_options, dataset_options, out_dir,
                    overwrite, no_plot, quiet) -> None:
    """``run --method multirobot``: one TUM file per robot (``robotN.tum``, the first robot's
    frame), landmarks.csv, metrics.json (per robot and merged) and multirobot.png."""
    from .estimators.multirobot import MultiRobotConfig
    from .multirobot_runner import load_multirobot, run_multirobot, write_multirobot
    from .reporting import io

    options = dict(estimator_options)
    if association:
        front = dict(options.get("front_end", {}))
        local = dict(front.get("local", {}))
        local["association"] = {**local.get("association", {}), "mode": association}
        options["front_end"] = {**front, "local": local}
    config = _validated(config_file, "estimator", lambda: MultiRobotConfig.model_validate(options))
    io.check_output_dir(out_dir, overwrite)
    dataset = load_multirobot(dataset_spec, seed, dataset_options)
    result = run_multirobot(dataset, config)
    out = io.prepare_output_dir(out_dir, overwrite)
    metrics = write_multirobot(result, dataset, out, plot=not no_plot)
    if not quiet:
        for name, row in metrics["robots"].items():
            where = f"{row['anchor_how']} at {row['anchor_time']:.1f} s" if row.get("anchor_how") else "not anchored"
            ate = f"{row['ate_world']:.3f} m" if "ate_world" in row else "–"
            click.echo(f"{name}: {where}, ATE in {dataset.robot_names[0]}'s frame {ate}")
        click.echo(f"merged: ATE {metrics['merged'].get('ate_world', float('nan')):.3f} m, "
                   f"{metrics['merged']['map_size']} landmarks\nwrote {out}/")


def _table_for(source: Path | None, file_config: dict[str, Any], table: str, key: str, saved: str | None,
               chosen: str, same: bool) -> dict[str, Any]:
    """The ``[table]`` of the configuration file, or ``{}`` (with a warning) when the command line
    chose another ``[run].key`` than the file's (``same`` is false): the table configures what
    the file chose (a submap configuration is no EKF's, a toolbox world's no Victoria Park's)."""
    options = file_config.get(table) or {}
    if options and saved is not None and not same:
        warnings.warn(f"{source}: [{table}] is for {key} {saved!r}, not {chosen!r}: ignored ({chosen!r} uses its defaults)")
        return {}
    return options


def _with_association(options: dict[str, Any], method: str, mode: str) -> dict[str, Any]:
    """A copy of the estimator ``options`` with the association mode set where ``method`` keeps it."""
    from .estimators import estimator_class

    path = estimator_class(method).association_path
    if path is None:
        raise click.BadParameter(f"method {method!r} has no association choice", param_hint="--association")
    options = dict(options)
    node = options
    for name in path[:-1]:
        node[name] = dict(node.get(name, {}))
        node = node[name]
    node[path[-1]] = {**node.get(path[-1], {}), "mode": mode}
    return options


SPEC_PATH_FIELDS = ("path", "world_file")
"""The configuration field a ``KIND:ARG`` spec's argument fills: ``path`` for every file loader,
``world_file`` for ``toolbox:PATH.mat``."""


def _pinned(spec: str, world: BaseModel) -> tuple[str, BaseModel]:
    """``spec`` and its validated configuration ``world`` with every path made absolute, the
    spec's argument included (``isam:victoria_park/victoriaPark.txt`` found under the datasets
    folder becomes ``isam:/abs/…/victoriaPark.txt``): the config.toml a run writes then
    reproduces it from any directory, ``SUBMAP_SLAM_DATA`` set or not. ``sim:WORLD`` stays."""
    absolute = {name: value.absolute() for name, value in world if isinstance(value, Path)}
    world = world.model_copy(update=absolute)
    kind = spec.partition(":")[0]
    arg = next((absolute[name] for name in SPEC_PATH_FIELDS if name in absolute), None)
    return (spec if kind == "sim" or arg is None else f"{kind}:{arg}"), world


def _same_dataset(chosen: str, saved: str | None) -> bool:
    """Whether two specs name one dataset: equal, or equal once pinned (:func:`_pinned`)."""
    if saved is None or chosen == saved:
        return True
    from .datasets import dataset_config

    try:
        return _pinned(chosen, dataset_config(chosen))[0] == _pinned(saved, dataset_config(saved))[0]
    except (ValueError, OSError):
        return False


def _scalar_diagnostics(diagnostics: dict[str, Any]) -> dict[str, Any]:
    """The counters and messages of a diagnostics dict (per-step series stay out of metrics.json)."""
    def message_list(v):
        return isinstance(v, list) and all(isinstance(x, str) for x in v)

    return {k: v for k, v in diagnostics.items() if isinstance(v, (int, float, str)) or message_list(v)}
