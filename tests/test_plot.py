"""Figures without a display: axes, lines, labels, files; qfit plot reads the
last fit's results and does not refit; commands that don't plot don't
import matplotlib."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from qfit.cli import main
from resultkit import fit, synthetic_result, write_project

matplotlib = pytest.importorskip("matplotlib")

from qfit import plot, plot_data  # noqa: E402  (after the skip)
from qfit.io.eigfile import read_eigenvalues  # noqa: E402


def _data_lines(ax):
    """Lines with data (axhline/axvline span the axes in axes coordinates)."""
    return [line for line in ax.get_lines() if len(np.atleast_1d(line.get_xdata())) > 2]


def test_output_figure_whole_horizon_and_windows():
    result = synthetic_result()
    fig = plot.figure_outputs(result, windows=[(1.0, 1.5), (3.0, 4.0)])
    axes = fig.get_axes()
    assert len(axes) == 2 * 3  # 2 outputs x (whole + 2 windows)
    for ax in axes:
        observed, simulated = ax.get_lines()
        assert (observed.get_label(), simulated.get_label()) == ("observed", "simulated")
        assert simulated.get_zorder() > observed.get_zorder()   # the model line on top
        assert observed.get_rasterized() and not simulated.get_rasterized()
    # one time axis per column: labelled below the last row only
    assert [ax.get_xlabel() for ax in axes] == [""] * 3 + ["time [s]"] * 3
    assert [axes[i].get_ylabel() for i in (0, 3)] == ["position [m]", "spring_force [N]"]
    assert axes[0].get_title() == ("position   delay 0.1 s (at bound), "
                                   "offset 0.050000 ± 0.000060 m")
    assert axes[3].get_title() == "spring_force (not fitted)"   # no delay or offset unknown
    whole, zoom = axes[0], axes[1]
    assert whole.get_xlim() == (0.0, 4.0) and zoom.get_xlim() == (1.0, 1.5)
    t = zoom.get_lines()[1].get_xdata()
    assert t.min() >= 1.0 and t.max() <= 1.5 and len(t) == 51
    np.testing.assert_array_equal(whole.get_lines()[1].get_ydata(),
                                  result.trajectory.outputs[0])
    assert len(whole.patches) == 2  # the two windows shaded on the whole-horizon plot
    assert zoom.get_title() == "position, 1 .. 1.5 s"


def test_plot_fit_draws_into_a_given_axes():
    from matplotlib.figure import Figure

    result = synthetic_result()
    ax = Figure().add_subplot()
    assert plot.plot_fit(result, "spring_force", ax=ax) is ax
    assert len(ax.get_lines()) == 2 and ax.get_ylabel() == "spring_force [N]"
    assert plot.plot_fit(result).get_ylabel() == "position [m]"  # a new figure


def test_residual_file_round_trip(tmp_path):
    from qfit.io.residuals import read_residuals, write_residuals

    result = synthetic_result()
    write_residuals(result, tmp_path / "osc.residuals")
    again = read_residuals(tmp_path / "osc.residuals")
    assert [(r.output, r.name, r.unit, r.used, r.sample_rate) for r in again] == \
        [(0, "position", "m", True, 100.0), (1, "spring_force", "N", False, 100.0)]
    for before, after in zip(result.residuals, again):
        for field in ("time", "raw", "weighted"):
            np.testing.assert_allclose(getattr(after, field), getattr(before, field), rtol=1e-11)
    from qfit.io.residuals import ResidualFileError

    header = ('# outputs: [{"output": 0, "name": "a]b", "unit": "N [m]", "used": true, '
              '"sample_rate": 100.0}]\n')
    (tmp_path / "odd.residuals").write_text(header + "0 1 2 3\n")
    (odd,) = read_residuals(tmp_path / "odd.residuals")
    assert (odd.output, odd.name, odd.unit, list(odd.weighted)) == (0, "a]b", "N [m]", [3.0])
    (tmp_path / "empty.residuals").write_text(header)
    assert len(read_residuals(tmp_path / "empty.residuals")[0].time) == 0   # no warning
    bad = {"0 1 2\n": "expected 4 columns, found 3",
           "0 1 2 3\n1 1 2 3\n": "rows of output 1, which the header does not describe"}
    for rows, message in bad.items():
        (tmp_path / "bad.residuals").write_text(header + rows)
        with pytest.raises(ResidualFileError) as info:
            read_residuals(tmp_path / "bad.residuals")
        assert str(info.value) == f"{tmp_path / 'bad.residuals'}: {message}"
    (tmp_path / "bad.residuals").write_text(header.replace("100.0", '"x"') + "0 1 2 3\n")
    with pytest.raises(ResidualFileError, match="cannot read the residual file"):
        read_residuals(tmp_path / "bad.residuals")


def test_residual_figure_a_row_per_output():
    """Per output the residuals over time (every sample, rasterised, and the
    running mean), their histogram on the same residual axis, their
    autocorrelation."""
    result = synthetic_result()
    fig = plot.figure_residuals(result)
    axes = np.reshape(fig.get_axes(), (2, 3))
    for (series, histogram, acf), res in zip(axes, result.residuals):
        points, mean = _data_lines(series)
        np.testing.assert_array_equal(points.get_xdata(), res.time)
        np.testing.assert_array_equal(points.get_ydata(), res.weighted)
        assert points.get_rasterized() and points.get_linestyle() == "None"
        width = len(res.time) // 50    # 7: the running mean over n/50 samples
        np.testing.assert_allclose(mean.get_ydata()[0], res.weighted[:width].mean(), rtol=1e-12)
        assert len(mean.get_ydata()) == len(res.time) - width + 1
        assert series.get_ylabel() == "weighted residual"
        assert histogram.get_shared_y_axes().joined(histogram, series)
        np.testing.assert_allclose(_data_lines(acf)[0].get_ydata(),
                                   plot_data.autocorrelation(res.weighted))
    assert axes[0][0].get_title() == "position   RMS 0.0707, mean 0.00, n = 381"
    assert axes[1][0].get_title().startswith("spring_force (not fitted)   RMS")
    assert [ax.get_xlabel() for ax in axes[1]] == ["time [s]", "density", "lag [samples]"]
    assert [ax.get_title() for ax in axes[0][1:]] == ["histogram", "autocorrelation"]


def test_correlation_heat_map_with_names():
    result = synthetic_result()
    fig = plot.figure_correlation(result)
    heat, colorbar = fig.get_axes()
    (image,) = heat.get_images()
    np.testing.assert_array_equal(image.get_array(), result.correlation)
    assert image.get_clim() == (-1.0, 1.0)
    assert [t.get_text() for t in heat.get_xticklabels()] == list(result.covariance_names)
    assert [t.get_text() for t in heat.get_yticklabels()] == list(result.covariance_names)
    assert len(heat.texts) == 16 and heat.texts[1].get_text() == "-0.39"
    assert colorbar.get_ylabel() == "correlation"


def test_eigenvalues_in_the_complex_plane(tmp_path):
    times = [0.0, 1.0, 2.0]
    real = [[-0.15, -0.15], [-0.2, -0.2], [-0.1, -3.0]]
    imag = [[2.0, -2.0], [2.1, -2.1], [0.0, 0.0]]
    path = tmp_path / "osc.eig.yaml"
    path.write_text(yaml.safe_dump({"times": times, "eigenvalues_real": real,
                                    "eigenvalues_imag": imag, "clusters": []}))
    eig = read_eigenvalues(path)
    fig = plot.figure_eigenvalues(eig, "osc.qfp")
    ax, colorbar = fig.get_axes()
    (points,) = ax.collections
    np.testing.assert_allclose(points.get_offsets(), np.column_stack(
        [np.ravel(real), np.ravel(imag)]))
    np.testing.assert_allclose(points.get_array(), [0, 0, 1, 1, 2, 2])
    assert ax.get_xlabel() == "Re λ [1/s]" and ax.get_ylabel() == "Im λ [1/s]"
    assert colorbar.get_ylabel() == "time [s]"
    assert ax.get_xscale() == "linear"
    stiff = {"times": eig["times"], "eigenvalues": eig["eigenvalues"] * [[1, 1000]]}
    assert plot.plot_eigenvalues(stiff).get_xscale() == "symlog"  # real parts over decades
    path.write_text("times: [0, 1]\neigenvalues_real: [[1]]\neigenvalues_imag: [[1]]\n")
    from qfit.errors import QfitError
    with pytest.raises(QfitError, match="do not match"):
        read_eigenvalues(path)


def test_write_figures_atomically_png_and_pdf(tmp_path):
    result = synthetic_result()
    written = plot.write_figures(result, tmp_path, "osc", windows=[(1, 2)])
    assert [p.name for p in written] == ["osc.outputs-1.png", "osc.residuals-1.png",
                                         "osc.correlation.png"]
    for p in written:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    pdf = plot.write_figures(result, tmp_path, "osc", fmt="pdf")
    assert [p.name for p in pdf] == ["osc.outputs.pdf", "osc.residuals.pdf",
                                     "osc.correlation.pdf"]
    assert all(p.read_bytes()[:5] == b"%PDF-" for p in pdf)
    again = plot.write_figures(result, tmp_path / "again", "osc", fmt="pdf")
    assert [p.read_bytes() for p in pdf] == [p.read_bytes() for p in again]  # no dates
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".")) == []


def test_a_failing_figure_leaves_no_file(tmp_path, monkeypatch):
    result = synthetic_result()
    fig = plot.figure_correlation(result)
    monkeypatch.setattr(fig, "savefig", lambda *a, **k: (_ for _ in ()).throw(OSError("full")))
    with pytest.raises(OSError):
        plot.save_figure(fig, tmp_path / "x.png")
    assert list(tmp_path.iterdir()) == []


@pytest.fixture(scope="module")
def fitted(tmp_path_factory):
    folder = tmp_path_factory.mktemp("plot")
    project = write_project(folder, curvature=2.0)
    assert fit(project, "--plot", "--window", "1:2") == 0
    return project


def test_fit_plot_option_writes_the_figures(fitted):
    folder = fitted.parent
    for name in ("outputs-1", "residuals-1", "correlation"):
        assert (folder / f"osc.{name}.png").stat().st_size > 10_000
    assert not (folder / "osc.outputs-2.png").exists()   # two outputs: one page
    assert not (folder / "osc.eig.png").exists()


def test_qfit_plot_reads_the_last_fit_without_refitting(fitted, tmp_path):
    folder = fitted.parent
    before = {p.name: (p.stat().st_mtime_ns, p.read_bytes())
              for p in folder.iterdir() if p.suffix in (".m", ".yaml", ".plot", ".json")}
    (folder / "osc.eig.yaml").write_text(yaml.safe_dump({
        "times": [0.0, 2.0], "eigenvalues_real": [[-0.15, -0.15], [-0.15, -0.15]],
        "eigenvalues_imag": [[2.0, -2.0], [1.9, -1.9]], "clusters": []}))
    assert main(["plot", "-q", str(fitted), "--window", "0.5:1", "--format", "svg"]) == 0
    after = {name: ((folder / name).stat().st_mtime_ns, (folder / name).read_bytes())
             for name in before}
    assert after == before
    for name in ("outputs-1", "residuals-1", "correlation", "eig"):
        assert (folder / f"osc.{name}.svg").read_text().lstrip().startswith("<?xml")


def test_eigenvalues_older_than_the_fit_are_not_plotted(fitted, capsys):
    import os

    folder = fitted.parent
    eig = folder / "osc.eig.yaml"
    eig.write_text(yaml.safe_dump({
        "times": [0.0], "eigenvalues_real": [[-0.15, -0.15]],
        "eigenvalues_imag": [[2.0, -2.0]], "clusters": []}))
    results = folder / "osc.yaml"
    stamp = results.stat().st_mtime_ns
    os.utime(eig, ns=(stamp - 10**9, stamp - 10**9))       # written before the fit
    (folder / "osc.eig.pdf").unlink(missing_ok=True)
    assert main(["plot", str(fitted), "--format", "pdf"]) == 0
    assert not (folder / "osc.eig.pdf").exists()
    assert (folder / "osc.outputs.pdf").exists()
    err = capsys.readouterr().err
    assert f"qfit: warning: {eig} is older than the fit results osc.yaml" in err


def test_plot_residuals_match_the_fit_norms(fitted):
    """The residual file holds the objective's residuals (their squares sum to
    chi2) and the ones the norms were computed from."""
    from qfit.io.residuals import read_residuals
    from qfit.io.summary import read_summary

    folder = fitted.parent
    summary = read_summary(folder / "osc.yaml")
    norms = summary["outputs"]
    residuals = read_residuals(folder / "osc.residuals")
    fitted_sum = sum(r.weighted @ r.weighted for r in residuals if r.used)
    assert fitted_sum == pytest.approx(summary["chi2"], rel=1e-10)   # the objective's residuals
    assert [r.name for r in residuals] == list(norms)
    for res in residuals:
        expected = norms[res.name]
        assert len(res.weighted) == expected["n"]
        assert np.sqrt(res.weighted @ res.weighted) == pytest.approx(expected["weighted_l2"],
                                                                     rel=1e-10)
        assert np.abs(res.raw).sum() == pytest.approx(expected["unweighted_l1"], rel=1e-10)


def test_plot_from_the_m_file_and_errors(fitted, tmp_path, capsys):
    import shutil

    for name in ("osc.qfp", "osc.m", "osc.plot", "osc.residuals"):
        shutil.copy(fitted.parent / name, tmp_path / name)
    shutil.copytree(fitted.parent / "data", tmp_path / "data")
    assert main(["plot", "-q", str(tmp_path / "osc.qfp")]) == 0  # no .yaml: reads the .m
    assert (tmp_path / "osc.correlation.png").exists()
    assert main(["plot", "-q", str(tmp_path / "osc.qfp"), "--window", "5:6"]) == 2
    assert "outside the horizon" in capsys.readouterr().err
    (tmp_path / "osc.residuals").write_text("# qfit residuals\n")
    assert main(["plot", str(tmp_path / "osc.qfp")]) == 2
    assert capsys.readouterr().err == (f"qfit: error: {tmp_path / 'osc.residuals'}: not a qfit "
                                       f"residual file (no '# outputs:' header); run 'qfit "
                                       f"{tmp_path / 'osc.qfp'}' again\n")
    (tmp_path / "osc.plot").unlink()
    assert main(["plot", str(tmp_path / "osc.qfp")]) == 2
    assert "run 'qfit" in capsys.readouterr().err
    with pytest.raises(SystemExit) as info:
        main(["plot", str(tmp_path / "osc.qfp"), "--window", "2"])
    assert info.value.code == 2


def test_read_trajectory_round_trip(tmp_path):
    from qfit.io.plotfile import write_plot

    result = synthetic_result(n_samples=11)
    write_plot(result, tmp_path / "x.plot")
    traj = plot.read_trajectory(tmp_path / "x.plot")
    assert traj.state_names == ("x", "v") and traj.output_units == ("m", "N")
    np.testing.assert_allclose(traj.observed, result.trajectory.observed, rtol=1e-11)
    np.testing.assert_allclose(traj.states, result.trajectory.states, rtol=1e-11, atol=1e-15)


def test_commands_that_do_not_plot_do_not_import_matplotlib(fitted, tmp_path):
    folder = fitted.parent
    script = f"""
import sys
from qfit.cli import build_parser, main
build_parser()
for argv in (["deps", {str(fitted)!r}], ["diff", {str(folder / 'osc.m')!r}, {str(folder / 'osc.yaml')!r}],
             ["check", "-q", {str(fitted)!r}], ["-q", "-o", {str(tmp_path)!r}, {str(fitted)!r}]):
    assert main(argv) == 0, argv
    assert "matplotlib" not in sys.modules, argv
print("ok")
"""
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          cwd=Path(__file__).resolve().parents[1])
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip().endswith("ok")


def test_dpi_option_is_bounded():
    import argparse

    import pytest as _pytest

    from qfit.commands.plot import dpi

    assert dpi("150") == 150
    for bad in ("0", "-5", "100000", "x"):
        with _pytest.raises(argparse.ArgumentTypeError):
            dpi(bad)


# ----------------------------------------------------------------------------- pages

def _many_outputs(n: int, n_samples: int = 101):
    """The synthetic result with ``n`` fitted outputs y0 .. y{n-1}, each with residuals."""
    from dataclasses import replace

    from qfit.fit.result import OutputNorms, OutputResiduals, Trajectory

    base = synthetic_result(n_samples=n_samples)
    t = base.trajectory.time
    names = tuple(f"y{k}" for k in range(n))
    model = np.vstack([np.sin((k + 1) * t) for k in range(n)])
    traj = Trajectory(time=t, states=base.trajectory.states, outputs=model, observed=model + 0.01,
                      state_names=base.trajectory.state_names,
                      state_units=base.trajectory.state_units, output_names=names,
                      output_units=("m",) * n)
    residuals = tuple(OutputResiduals(k, names[k], "m", True, 100.0, t, 0.01 * np.cos(7 * t),
                                      np.cos(7 * (k + 1) * t)) for k in range(n))
    norms = tuple(OutputNorms(name, "m", True, len(t), 100.0, 1.0, 1.0, 1.0, 1.0)
                  for name in names)
    return replace(base, trajectory=traj, residuals=residuals, outputs=norms)


@pytest.mark.parametrize("n", range(1, 14))
def test_outputs_are_split_into_even_pages_of_at_most_four(n):
    pages = plot_data.output_pages(n)
    assert len(pages) == -(-n // 4)
    sizes = [len(p) for p in pages]
    assert max(sizes) <= 4 and max(sizes) - min(sizes) <= 1
    assert sorted(sizes, reverse=True) == sizes          # fuller pages first
    assert [i for p in pages for i in p] == list(range(n))


def test_page_split_examples():
    assert plot_data.output_pages(8) == [[0, 1, 2, 3], [4, 5, 6, 7]]   # the demo
    assert plot_data.output_pages(5) == [[0, 1, 2], [3, 4]]
    assert plot_data.output_pages(0) == [[]]                          # a page that says so
    assert plot_data.output_pages(6, per_page=2) == [[0, 1], [2, 3], [4, 5]]
    with pytest.raises(ValueError):
        plot_data.output_pages(3, per_page=0)


def _pdf_pages(path) -> int:
    """Page objects of a PDF, counted without a PDF library: matplotlib writes
    the objects uncompressed, one '/Type /Page' per page and one '/Type /Pages'."""
    import re

    data = path.read_bytes()
    pages = len(re.findall(rb"/Type\s*/Page(?![A-Za-z])", data))
    (count,) = re.findall(rb"/Type\s*/Pages\s*/Kids\s*\[[^\]]*\]\s*/Count\s*(\d+)", data) or \
        re.findall(rb"/Count\s*(\d+)", data)
    assert int(count) == pages
    return pages


def test_pages_of_png_or_one_pdf(tmp_path):
    result = _many_outputs(9)
    pages = plot.figure_pages(result)
    assert {kind: len(p) for kind, p in pages.items()} == {"outputs": 3, "residuals": 3,
                                                           "correlation": 1}
    first = pages["outputs"][0]()
    assert [ax.get_ylabel() for ax in first.get_axes()] == ["y0 [m]", "y1 [m]", "y2 [m]"]
    assert first._suptitle.get_text().endswith("(converged), page 1 of 3")
    assert len(pages["residuals"][2]().get_axes()) == 3 * 3     # y6 .. y8, three panels each
    small = _many_outputs(3)                  # 1 per page: 3 pages of small figures, drawn fast
    written = plot.write_figures(small, tmp_path, "big", per_page=1, dpi=20)
    assert [p.name for p in written] == [
        "big.outputs-1.png", "big.outputs-2.png", "big.outputs-3.png", "big.residuals-1.png",
        "big.residuals-2.png", "big.residuals-3.png", "big.correlation.png"]
    assert all(p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for p in written)
    assert plot.figure_paths(tmp_path, "big", "png", {"outputs": 3, "residuals": 3}) == {
        "outputs": written[0:3], "residuals": written[3:6], "correlation": [written[6]],
        "eig": [tmp_path / "big.eig.png"]}
    pdf = plot.write_figures(small, tmp_path, "big", fmt="pdf", per_page=1)
    assert [p.name for p in pdf] == ["big.outputs.pdf", "big.residuals.pdf",
                                     "big.correlation.pdf"]
    assert [_pdf_pages(p) for p in pdf] == [3, 3, 1]
    again = plot.save_pages(plot.figure_pages(small, per_page=1)["outputs"],
                            tmp_path / "again.pdf")
    assert again.read_bytes() == pdf[0].read_bytes()          # no dates: the same bytes
    png_again = plot.save_figure(plot.figure_pages(small, per_page=1)["outputs"][0](),
                                 tmp_path / "again.png", dpi=20)
    assert png_again.read_bytes() == written[0].read_bytes()
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []


def test_fewer_pages_than_before_remove_the_stale_ones(tmp_path):
    for name in ("big.outputs-2.png", "big.outputs-3.png", "big.outputs-5.png",
                 "big.residuals-2.png", "big.outputs-2.svg", "big.outputs.png"):
        (tmp_path / name).write_bytes(b"an earlier run's page")
    written = plot.write_figures(_many_outputs(2), tmp_path, "big", dpi=20)
    assert [p.name for p in written] == ["big.outputs-1.png", "big.residuals-1.png",
                                         "big.correlation.png"]
    # pages 2 and 3 would pass for this fit's; a page after a gap, other formats and
    # other names are not this run's to remove
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "big.correlation.png", "big.outputs-1.png", "big.outputs-2.svg", "big.outputs-5.png",
        "big.outputs.png", "big.residuals-1.png"]


# ----------------------------------------------------------------------------- outputs

def test_title_gives_the_fitted_delay_and_offset():
    from resultkit import with_estimate

    result = with_estimate(synthetic_result(), "delay(position)", at_bound=False,
                           value=0.03103152, std=0.003991)
    title = plot.output_title(result, 0)
    assert title == "position   delay 0.0310 ± 0.0040 s, offset 0.050000 ± 0.000060 m"
    assert plot.figure_outputs(result).get_axes()[0].get_title() == title
    fixed = with_estimate(result, "offset(position)", fixed=True, value=0.05)
    assert plot.output_title(fixed, 0).endswith("s, offset 0.05 m (fixed)")
    both = with_estimate(fixed, "delay(position)", fixed=True, value=0.0)
    assert plot.output_title(both, 0) == "position   delay 0 s, offset 0.05 m (both fixed)"
    nan_std = with_estimate(result, "delay(position)", std=float("nan"))
    assert plot.output_title(nan_std, 0).startswith("position   delay 0.03103 s, offset")


def test_estimates_are_rounded_to_the_second_digit_of_their_std():
    cases = {(-0.03113378, 0.0003117): "-0.03113 ± 0.00031", (7511.02, 30.86): "7511 ± 31",
             (7511.02, 998.0): "7510 ± 1000", (1598.151, 1.983): "1598.2 ± 2.0",
             (1.5, float("nan")): "1.5", (0.1, None): "0.1", (0.0, 0.0): "0",
             (2.5e7, 3e5): "2.5e+07 ± 3e+05"}
    for (value, std), text in cases.items():
        assert plot_data.format_estimate(value, std) == text


def test_a_1khz_observed_trace_is_thinned_to_its_envelope():
    result = synthetic_result(n_samples=37001)
    traj = result.trajectory
    ax = plot.plot_output(result, 1)
    observed, simulated = ax.get_lines()
    assert len(observed.get_xdata()) <= plot_data.DISPLAY_POINTS
    assert np.nanmax(observed.get_ydata()) == np.nanmax(traj.observed[1])
    assert np.nanmin(observed.get_ydata()) == np.nanmin(traj.observed[1])
    assert np.all(np.diff(observed.get_xdata()) > 0)
    zoom = plot.plot_output(result, 1, window=(1.0, 1.1))
    assert len(zoom.get_lines()[0].get_xdata()) == 926          # a zoom shows every point


def test_min_max_thinning_keeps_each_buckets_extremes_in_time_order():
    t = np.arange(12.0)
    y = np.array([0, 5, 1, 2, -3, 4, 9, 9, 9, np.nan, np.nan, np.nan])
    thin_t, thin_y = plot_data.thin_for_display(t, y, max_points=8)   # 4 buckets of 3
    np.testing.assert_array_equal(thin_t, [0, 1, 4, 5, 6, 9])
    np.testing.assert_array_equal(thin_y, [0, 5, -3, 4, 9, np.nan])   # a gap stays a gap
    same = plot_data.thin_for_display(t, y, max_points=12)
    assert same[1] is not None and len(same[0]) == 12


def test_controls_panel_on_top_of_every_output_page():
    result = synthetic_result()
    t = np.arange(501) * 0.01                               # 5 s, longer than the horizon
    u = plot.ControlSignal("u", "V", t, np.sin(t))
    fig = plot.figure_outputs(result, windows=[(1.0, 2.0)], controls=[u])
    axes = np.reshape(fig.get_axes(), (3, 2))
    panel, zoom = axes[0]
    (line,) = panel.get_lines()
    assert (panel.get_title(), panel.get_ylabel()) == ("control input", "u [V]")
    np.testing.assert_array_equal(line.get_xdata(), t[t <= 4.0])     # over the horizon
    np.testing.assert_array_equal(line.get_ydata(), np.sin(t[t <= 4.0]))
    assert zoom.get_title() == "control input, 1 .. 2 s" and zoom.get_xlim() == (1.0, 2.0)
    assert len(panel.patches) == 1                           # the window shaded
    assert [ax.get_ylabel() for ax in axes[1:, 0]] == ["position [m]", "spring_force [N]"]
    pages = plot.figure_pages(_many_outputs(5), controls=[u])["outputs"]
    assert [ax.get_title() for ax in pages[1]().get_axes()][0] == "control input"


def test_controls_share_a_panel_per_unit():
    t = np.arange(5.0)
    signals = [plot.ControlSignal(name, unit, t, t) for name, unit in
               [("a", "V"), ("b", "N"), ("c", "V"), ("d", "m"), ("e", "s"), ("f", "A")]]
    groups = plot.control_groups(signals[:3])
    assert [[u.name for u in g] for g in groups] == [["a", "c"], ["b"]]
    groups = plot.control_groups(signals)
    assert [[u.name for u in g] for g in groups] == [["a", "c"], ["b"], ["d", "e", "f"]]
    ax = plot.plot_controls(groups[0])
    assert ax.get_ylabel() == "control inputs [V]" and ax.get_title() == "control inputs"
    assert [t.get_text() for t in ax.get_legend().get_texts()] == ["a [V]", "c [V]"]
    assert plot.plot_controls(groups[2]).get_ylabel() == "control inputs"


# ----------------------------------------------------------------------------- residuals

def test_residual_histogram_is_a_density_against_the_standard_normal():
    from dataclasses import replace

    values = np.random.default_rng(5).standard_normal(20000)
    res = replace(synthetic_result().residuals[0], time=np.arange(20000) * 0.001,
                  raw=values, weighted=values)
    ax = plot.plot_residual_histogram(res)
    (bars,) = ax.patches
    heights, edges, _ = bars.get_data()
    assert np.sum(heights * np.diff(edges)) == pytest.approx(1.0, rel=1e-12)   # unit area
    assert (edges[0], edges[-1], len(heights)) == (values.min(), values.max(), 60)
    centres = (edges[1:] + edges[:-1]) / 2
    assert np.max(np.abs(heights - plot_data.normal_density(centres))) < 0.04
    (density,) = ax.get_lines()                   # horizontal: x the density, y the residual
    x, y = density.get_xdata(), density.get_ydata()
    np.testing.assert_allclose(x, np.exp(-y ** 2 / 2) / np.sqrt(2 * np.pi), rtol=1e-14)
    area = np.sum((x[1:] + x[:-1]) / 2 * np.diff(y))          # N(0, 1) over at least -4 .. 4
    assert area == pytest.approx(1.0, abs=1e-4)
    assert density.get_label() == "N(0, 1)"
    narrow = plot_data.histogram_density(0.01 * values[:400])      # sigma too large
    assert len(narrow[0]) == 20 and np.ptp(narrow[1]) < 0.1        # bins of its own range
    assert np.sum(narrow[0] * np.diff(narrow[1])) == pytest.approx(1.0, rel=1e-12)
    ax = plot.plot_residual_histogram(replace(res, weighted=0.01 * values[:400]))
    assert ax.get_lines()[0].get_ydata()[[0, -1]].tolist() == [-4.0, 4.0]   # N(0, 1) as before
    heights, edges = plot_data.histogram_density([0.5, np.nan, 0.7])
    assert len(heights) == 10 and np.sum(heights * np.diff(edges)) == pytest.approx(1.0)


def test_autocorrelation_of_known_sequences():
    acf = plot_data.autocorrelation
    # e = (-1.5, -0.5, 0.5, 1.5), sum e^2 = 5
    np.testing.assert_allclose(acf([1.0, 2.0, 3.0, 4.0]), [1.0, 0.25, -0.3, -0.45], rtol=1e-14)
    n = 10
    np.testing.assert_allclose(acf([1.0, -1.0] * 5, max_lag=4),
                               [(-1) ** k * (n - k) / n for k in range(5)], rtol=1e-14)
    assert acf([1.0, 2.0, np.nan, 3.0, 4.0])[1] == pytest.approx(0.25)   # NaN dropped
    white = acf(np.random.default_rng(1).standard_normal(4000))
    assert white[0] == 1.0 and len(white) == plot_data.MAX_LAG + 1
    assert np.mean(np.abs(white[1:]) < plot_data.white_noise_band(4000)) > 0.85
    assert len(acf([])) == 0
    constant = acf([2.0, 2.0, 2.0])
    assert constant[0] == 1.0 and np.isnan(constant[1:]).all() and len(constant) == 3
    assert plot_data.white_noise_band(100) == pytest.approx(0.196, rel=1e-3)


def test_autocorrelation_panel():
    res = synthetic_result().residuals[0]
    ax = plot.plot_residual_autocorrelation(res, max_lag=20)
    (points,) = _data_lines(ax)
    np.testing.assert_array_equal(points.get_xdata(), np.arange(21))
    np.testing.assert_allclose(points.get_ydata(), plot_data.autocorrelation(res.weighted, 20))
    patch = ax.patches[0]     # a Rectangle (matplotlib >= 3.9) or a Polygon in data y
    band = patch.get_patch_transform().transform(patch.get_path().vertices)[:, 1]
    assert band.max() == pytest.approx(1.96 / np.sqrt(381), rel=1e-4)
    assert ax.texts[0].get_text() == "sample spacing ≈ 10 ms"


# ----------------------------------------------------------------------------- correlation

def _large_correlation():
    from dataclasses import replace

    n = 14
    names = tuple(f"u{k}" for k in range(n))
    corr = np.eye(n)
    entries = {(0, 1): 0.5, (2, 3): -0.97, (4, 5): 0.9, (1, 13): -0.8, (6, 7): 0.7,
               (8, 9): 0.6, (10, 11): -0.95, (12, 13): 0.3, (0, 13): 0.81, (3, 9): -0.6,
               (5, 11): 0.2, (7, 8): 0.99, (2, 13): np.nan}
    for (a, b), rho in entries.items():
        corr[a, b] = corr[b, a] = rho
    return replace(synthetic_result(), covariance_names=names, correlation=corr,
                   covariance=corr.copy())


def test_the_ten_strongest_pairs_of_a_constructed_correlation_matrix():
    result = _large_correlation()
    pairs = plot_data.strongest_pairs(list(result.covariance_names), result.correlation)
    # |rho| descending; the tie 0.6 keeps the matrix order (3, 9) before (8, 9); NaN left out
    assert pairs == [("u7", "u8", 0.99), ("u2", "u3", -0.97), ("u10", "u11", -0.95),
                     ("u4", "u5", 0.9), ("u0", "u13", 0.81), ("u1", "u13", -0.8),
                     ("u6", "u7", 0.7), ("u3", "u9", -0.6), ("u8", "u9", 0.6),
                     ("u0", "u1", 0.5)]
    assert plot_data.strongest_pairs(["a", "b"], [[1, 0.3], [0.3, 1]], 10) == [("a", "b", 0.3)]


def test_large_correlation_map_lists_the_strongest_pairs():
    result = _large_correlation()
    heat, listing, colorbar = plot.figure_correlation(result).get_axes()
    assert colorbar.get_ylabel() == "correlation"
    (image,) = heat.get_images()
    np.testing.assert_array_equal(image.get_array(), result.correlation)
    assert len(heat.texts) == 20                  # values in the 10 pairs' cells, both halves
    assert sorted(t.get_text() for t in heat.texts)[:2] == ["-0.60", "-0.60"]
    (text,) = listing.texts
    lines = text.get_text().splitlines()
    assert len(lines) == 10
    assert lines[0] == " 1  u7   u8   +0.990" and lines[9] == "10  u0   u1   +0.500"
    assert listing.get_title(loc="left") == "the 10 strongest correlations |ρ|"
    small = plot.figure_correlation(synthetic_result()).get_axes()
    assert len(small) == 2                        # 4 unknowns: numbers everywhere, no list


# ----------------------------------------------------------------------------- project controls

def controlled_text(k: float, b: float) -> str:
    """The driven decay project with a control in volts and an estimated delay."""
    from fitkit import driven_decay_text

    return driven_decay_text(k=k, b=b, u_unit="V", sigma=0.01,
                             geometry="geometry: 1\n  0 -0.1 0 0.1 n -1 0 1 y\n")


@pytest.fixture(scope="module")
def controlled(tmp_path_factory):
    from fitkit import copy_models, make_data

    folder = tmp_path_factory.mktemp("controlled")
    copy_models(folder)
    t = np.arange(401) * 0.01
    (folder / "u.txt").write_text("".join(f"{float(v)!r}\n" for v in np.sin(3 * t) + (t > 2)))
    make_data(folder, controlled_text(k=2.0, b=1.5), noise=0.01, seed=2)
    (folder / "fit.qfp").write_text(controlled_text(k=1.0, b=1.0))
    return folder / "fit.qfp"


def test_fit_plot_and_qfit_plot_draw_the_project_controls(controlled, monkeypatch, capsys):
    from qfit.commands.plot import read_controls

    drawn = []
    original = plot.figure_outputs
    monkeypatch.setattr(plot, "figure_outputs", lambda result, windows, outputs, controls,
                        page: drawn.append(controls) or original(result, windows, outputs,
                                                                 controls, page))
    assert fit(controlled, "--plot") == 0
    assert main(["plot", "-q", str(controlled)]) == 0
    assert len(drawn) == 2
    for controls in drawn:
        (u,) = controls
        assert (u.name, u.unit) == ("u", "V")
        t = np.arange(401) * 0.01
        np.testing.assert_array_equal(u.time, t)
        np.testing.assert_allclose(u.values, np.sin(3 * t) + (t > 2), rtol=1e-15)
    folder = controlled.parent
    assert (folder / "fit.outputs-1.png").stat().st_size > 10_000
    (folder / "u.txt").rename(folder / "u.moved")
    try:
        assert read_controls(controlled) == ()
        capsys.readouterr()
        assert main(["plot", str(controlled)]) == 0          # the figures, without controls
        err = capsys.readouterr().err
        (warning,) = [line for line in err.splitlines() if "warning" in line]
        assert warning.startswith("qfit: warning: control inputs not plotted: ")
        assert "u.txt" in warning and drawn[-1] == ()
    finally:
        (folder / "u.moved").rename(folder / "u.txt")


def test_a_project_without_controls_is_not_bound_again(fitted, monkeypatch):
    from qfit import api
    from qfit.commands.plot import read_controls

    monkeypatch.setattr(api, "bind", lambda *a, **k: pytest.fail("bound a project without "
                                                                 "controls"))
    assert read_controls(fitted) == ()
