"""``python -m pyquad.report <log or results dir> [--out DIR]``: every figure as a PNG, with an index.

The path may be

* a ``.mcap`` log: a ``flight sim`` scenario log or one SIL vehicle log;
* a ``flight sil`` report directory (``plan.json`` and ``v<i>.mcap``): one flight of all its
  vehicles;
* any other directory: each ``.mcap`` in it is a flight of its own, a ``delay_sweep.csv``
  (``cargo xtask thesis``) gives Figs 4.5 and 4.6, and its subdirectories are searched the same
  way (``results/`` gives every scenario log, SIL flight and sweep below it).

The figures go to ``--out`` (default: ``<log>_report/`` beside a log, ``<dir>/report/`` in a
directory), one subdirectory per flight, with ``index.md`` and ``index.html`` listing every
figure and, per log, whether it was complete or cut short (and why). It prints the index's
path; a path that holds nothing to plot exits with status 2 and says so.
"""

from __future__ import annotations

import argparse
import html
import os
import re
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Sequence

if TYPE_CHECKING:
    from matplotlib.figure import Figure as MplFigure

    from .plots import Flight

__all__ = ["Figure", "Section", "discover", "main", "write_report"]


@dataclass
class Figure:
    """One written figure."""

    name: str
    title: str
    #: The PNG, relative to the report directory.
    file: str


@dataclass
class Section:
    """The figures of one flight (or one sweep)."""

    name: str
    source: Path
    #: Notes shown above the figures (log end states, what could not be drawn).
    notes: list[str] = field(default_factory=list)
    figures: list[Figure] = field(default_factory=list)


def _is_sil_dir(path: Path) -> bool:
    from .plots import sil_logs

    return (path / "plan.json").is_file() and bool(sil_logs(path))


def discover(path: Path, exclude: Path | None = None) -> list[tuple[str, Path]]:
    """What a report of ``path`` draws: ``(kind, path)`` with kind ``log``, ``sil`` or ``sweep``."""
    if path.is_file():
        return [("log", path)] if path.suffix == ".mcap" else [("sweep", path)] if path.name == "delay_sweep.csv" else []
    if _is_sil_dir(path):
        return [("sil", path)]
    found: list[tuple[str, Path]] = []
    for entry in sorted(path.iterdir()):
        if exclude is not None and entry.resolve() == exclude.resolve():
            continue
        if entry.is_dir():
            found += discover(entry, exclude)
        elif entry.suffix == ".mcap":
            found.append(("log", entry))
        elif entry.name == "delay_sweep.csv":
            found.append(("sweep", entry))
    return found


def _slug(root: Path, path: Path) -> str:
    try:
        relative = path.resolve().relative_to(root.resolve())
        text = str(relative.with_suffix("")) if str(relative) != "." else path.resolve().stem
    except ValueError:
        text = path.stem
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", text).strip("_") or "flight"


def _log_notes(flight: Flight) -> list[str]:
    notes = []
    for log in flight.logs:
        if log.info.complete:
            notes.append(f"{log.path.name}: complete, {log.info.messages} messages")
        else:
            notes.append(
                f"{log.path.name}: CUT SHORT, read up to its last complete chunk ("
                f"{log.info.messages} messages): {log.info.truncation}"
            )
    return notes


def _save(fig: MplFigure, out: Path, dpi: int) -> None:
    import matplotlib.pyplot as plt

    fig.savefig(out, dpi=dpi)
    plt.close(fig)


def _flight_section(kind: str, path: Path, root: Path, out: Path, dpi: int) -> Section:
    from . import plots

    flight = plots.load(path)
    section = Section(name=_slug(root, path), source=path)
    section.notes = _log_notes(flight)
    folder = out / section.name
    folder.mkdir(parents=True, exist_ok=True)
    for name, title, fig in plots.figures(flight):
        file = folder / f"{name}.png"
        _save(fig, file, dpi)
        section.figures.append(Figure(name, title, str(file.relative_to(out))))
    return section


def _sweep_section(path: Path, root: Path, out: Path, dpi: int) -> Section:
    from . import plots

    section = Section(name=_slug(root, path), source=path)
    folder = out / section.name
    folder.mkdir(parents=True, exist_ok=True)
    for name, title, fig in plots.delay_sweep(path):
        file = folder / f"{name}.png"
        _save(fig, file, dpi)
        section.figures.append(Figure(name, title, str(file.relative_to(out))))
    return section


def _write_index(out: Path, source: Path, sections: list[Section]) -> Path:
    lines = [f"# Report of `{source}`", ""]
    total = sum(len(s.figures) for s in sections)
    lines += [f"{len(sections)} flight(s) or sweep(s), {total} figures.", ""]
    for s in sections:
        lines += [f"## {s.name}", "", f"Source: `{s.source}`", ""]
        lines += [f"- {n}" for n in s.notes]
        if s.notes:
            lines.append("")
        for f in s.figures:
            lines += [f"### {f.title}", "", f"![{f.name}]({f.file})", ""]
    index = out / "index.md"
    index.write_text("\n".join(lines))
    body = [f"<h1>Report of <code>{html.escape(str(source))}</code></h1>"]
    for s in sections:
        body.append(f"<h2>{html.escape(s.name)}</h2><p>Source: <code>{html.escape(str(s.source))}</code></p>")
        if s.notes:
            notes = "".join(
                f"<li>{html.escape(n)}</li>" for n in s.notes
            )
            body.append(f"<ul>{notes}</ul>")
        for f in s.figures:
            body.append(
                f'<figure><img src="{html.escape(f.file)}" alt="{html.escape(f.name)}" style="max-width:100%">'
                f"<figcaption>{html.escape(f.title)} ({html.escape(f.name)})</figcaption></figure>"
            )
    (out / "index.html").write_text(
        '<!doctype html><html><head><meta charset="utf-8"><title>pyquad report</title></head><body>'
        + "\n".join(body)
        + "</body></html>\n"
    )
    return index


def write_report(path: str | os.PathLike[str], out: str | os.PathLike[str] | None = None, dpi: int = 100) -> Path:
    """Writes the figures of ``path`` (module docstring) as PNGs under ``out`` with
    ``index.md`` and ``index.html``; returns the path of ``index.md``. Raises
    ``FileNotFoundError`` for a missing path and ``ValueError`` when it holds nothing to plot."""
    import matplotlib

    matplotlib.use("Agg")
    source = Path(path)
    if not source.exists():
        raise FileNotFoundError(f"{source}: no such file or directory")
    if out is None:
        out = source.parent / f"{source.stem}_report" if source.is_file() else source / "report"
    out = Path(out)
    items = discover(source, exclude=out)
    if not items:
        raise ValueError(f"{source}: nothing to plot (no .mcap log, SIL report directory or delay_sweep.csv)")
    out.mkdir(parents=True, exist_ok=True)
    root = source if source.is_dir() else source.parent
    sections = []
    for kind, item in items:
        if kind == "sweep":
            sections.append(_sweep_section(item, root, out, dpi))
        else:
            sections.append(_flight_section(kind, item, root, out, dpi))
    return _write_index(out, source, sections)


def main(argv: Sequence[str] | None = None) -> int:
    """The command line (module docstring); returns the exit status: 0, or 2 for a path that is
    missing or holds nothing to plot."""
    parser = argparse.ArgumentParser(prog="python -m pyquad.report", description=__doc__.split("\n")[0])
    parser.add_argument("path", help="a .mcap log, a flight sil report directory, or a results directory")
    parser.add_argument("--out", help="where the figures and the index go")
    parser.add_argument("--dpi", type=int, default=100, help="PNG resolution (default 100)")
    args = parser.parse_args(argv)
    try:
        index = write_report(args.path, args.out, args.dpi)
    except (FileNotFoundError, ValueError) as e:
        print(f"pyquad.report: {e}", file=sys.stderr)
        return 2
    print(index)
    return 0


if __name__ == "__main__":
    sys.exit(main())
