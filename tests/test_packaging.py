"""The package is installable as promised: every subpackage listed, grammar found."""

from __future__ import annotations

import configparser
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_every_package_is_listed_in_setup_cfg():
    config = configparser.ConfigParser()
    config.read(ROOT / "setup.cfg")
    listed = set(config["options"]["packages"].split())
    found = {".".join(p.parent.relative_to(ROOT).parts) for p in (ROOT / "qfit").rglob("__init__.py")}
    assert found - listed == set(), "add these packages to setup.cfg [options] packages"
    assert "qfit.grammar" in listed


def test_grammar_is_package_data():
    from importlib import resources

    assert resources.files("qfit.grammar").joinpath("qfp.lark").is_file()


def test_version_is_cheap_to_print():
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-X", "importtime", "-m", "qfit", "--version"],
                         capture_output=True, text=True)
    assert out.returncode == 0 and out.stdout.strip().startswith("qfit ")
    heavy = [name for name in ("numpy", "scipy", "lark", "matplotlib", "h5py")
             if f" {name}\n" in out.stderr or f"| {name}\n" in out.stderr]
    assert heavy == []
