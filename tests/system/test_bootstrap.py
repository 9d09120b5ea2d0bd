"""The venv's stamp (scripts/_bootstrap.py): a venv filled for another checkout is filled again."""

import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _bootstrap():
    spec = importlib.util.spec_from_file_location("encircle_bootstrap", ROOT / "scripts" / "_bootstrap.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_stamp_names_the_checkout_its_editable_packages_point_at(monkeypatch):
    # The packages are installed editable: a venv shared with another checkout would run that
    # checkout's code while the stamp, built from file contents alone, said it was up to date.
    boot = _bootstrap()
    files = boot._requirement_files(False, False)
    here = boot._stamp(files)
    assert boot._stamp(files) == here  # the same checkout: the venv is reused
    monkeypatch.setattr(boot, "ROOT", ROOT / "elsewhere")
    monkeypatch.setattr(boot, "PACKAGES", ())
    other = boot._stamp(files)
    monkeypatch.setattr(boot, "ROOT", ROOT)
    assert boot._stamp(files) != other
