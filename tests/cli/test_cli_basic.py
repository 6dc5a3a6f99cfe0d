import subprocess
import sys

from typer.testing import CliRunner

from msmctl import __version__
from msmctl.cli.app import app


def test_version_command_prints_package_version():
    result = CliRunner().invoke(app, ["version"])
    assert result.exit_code == 0
    assert result.stdout.strip() == __version__


def test_help_does_not_import_heavy_modules():
    code = (
        "import sys; from msmctl.cli.app import app; "
        "from typer.testing import CliRunner; CliRunner().invoke(app, ['--help']); "
        "print(','.join(m for m in ('numba', 'h5py', 'matplotlib', 'dask', 'scipy') "
        "if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""
