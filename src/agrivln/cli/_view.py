"""``agrivln view``: the static HTML viewer of run folders."""

from __future__ import annotations

from pathlib import Path

import typer


def register(app: typer.Typer) -> None:
    """Add ``view`` to ``app``."""

    @app.command("view")
    def view(
        run_dirs: list[Path] = typer.Argument(
            ...,
            help="One or more run folders (written by `agrivln eval`); two are compared side by side.",
        ),
        out: Path | None = typer.Option(
            None,
            "--out",
            help="Folder to write the site into (default: RUN_DIR/site of the first run).",
        ),
        open_browser: bool = typer.Option(
            False, "--open", help="Open the site in the default browser."
        ),
        copy_frames: bool = typer.Option(
            False,
            "--copy-frames",
            help="Make a self-contained site: downscaled copies of the frames inside it "
            "(by default the pages link the frames where they lie).",
        ),
    ) -> None:
        """Write an HTML site of runs: tables, charts, and every episode step by step."""
        from agrivln.evaluation import RunFolderError, read_run
        from agrivln.report import render_site

        try:
            runs = [read_run(path) for path in run_dirs]
            for problem in (p for run in runs for p in run.problems):
                typer.echo(f"warning: {problem}", err=True)
            index = render_site(runs, out, copy_frames=copy_frames)
        except RunFolderError as exc:
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(2) from None
        typer.echo(f"wrote {index}")
        if open_browser:
            import webbrowser

            webbrowser.open(index.resolve().as_uri())
