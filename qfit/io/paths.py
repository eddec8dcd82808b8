"""Where a fit's result files go."""

from __future__ import annotations

from pathlib import Path


def result_paths(project_path: Path, output_dir: str | None) -> dict[str, Path]:
    """``PROJECT.m``, ``.plot``, ``.yaml``, ``.residuals`` and ``.restart.json`` in
    ``output_dir``, else beside the project."""
    project_path = Path(project_path)
    folder = Path(output_dir) if output_dir else project_path.parent
    stem = project_path.stem
    return {"m": folder / f"{stem}.m", "plot": folder / f"{stem}.plot",
            "yaml": folder / f"{stem}.yaml", "residuals": folder / f"{stem}.residuals",
            "restart": folder / f"{stem}.restart.json"}
