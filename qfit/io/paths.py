"""Where a fit's result files go."""

from __future__ import annotations

from pathlib import Path


def result_paths(project_path: Path, output_dir: str | None,
                 experiments=()) -> dict[str, Path]:
    """``PROJECT.m``, ``.plot``, ``.yaml``, ``.residuals`` and ``.restart.json`` in
    ``output_dir``, else beside the project; for a joint project with
    ``experiments`` (their names) one ``PROJECT.<experiment>.plot`` each
    (keys ``plot:<experiment>``) in place of the ``.plot``."""
    project_path = Path(project_path)
    folder = Path(output_dir) if output_dir else project_path.parent
    stem = project_path.stem
    plots = ({f"plot:{name}": folder / f"{stem}.{name}.plot" for name in experiments}
             if experiments else {"plot": folder / f"{stem}.plot"})
    return {"m": folder / f"{stem}.m", **plots,
            "yaml": folder / f"{stem}.yaml", "residuals": folder / f"{stem}.residuals",
            "restart": folder / f"{stem}.restart.json"}
