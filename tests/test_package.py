"""Package-level promises: a light import, the CLI's help, the layout of DESIGN.md."""

import subprocess
import sys
from pathlib import Path

import pytest

from dashkb.cli import main

ROOT = Path(__file__).resolve().parents[1]


def test_import_is_light():
    code = (
        "import sys, dashkb, dashkb.cli, dashkb.errors, dashkb.perception.sensors, dashkb.perception.maps, "
        "dashkb.perception.world, dashkb.perception.sources; "
        "heavy = [m for m in ('torch', 'unified_planning', 'rdflib', 'matplotlib') if m in sys.modules]; "
        "print(','.join(heavy))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == "", f"import dashkb pulled in {out}"


def test_layout_of_design():
    for d in ("dashkb/perception", "dashkb/tbox", "dashkb/abox", "dashkb/planning", "ontology", "domains",
              "tests", "benchmarks"):
        assert (ROOT / d).is_dir(), d
    assert (ROOT / ".ci" / "run").is_file()


def test_cli_help(capsys):
    with pytest.raises(SystemExit) as info:
        main(["--help"])
    assert info.value.code == 0
    out = capsys.readouterr().out
    for cmd in ("info", "show", "simulate", "demo"):
        assert cmd in out


def test_cli_unknown_world_is_a_clear_error(capsys):
    code = main(["show", "map", "nowhere:1", "--out", "x.png"])
    assert code == 2
    err = capsys.readouterr().err
    assert "world 'nowhere:1': not a known form" in err
