"""The ``cleanmap`` command starts without the heavy libraries: building a command's parser, and
running ``cleanmap confidence`` (arithmetic), import none of them. Each check runs in a fresh
interpreter, whose ``sys.modules`` shows what was imported."""

import subprocess
import sys

import pytest

from cleanmap_train.cli import COMMANDS, build_parser

HEAVY = ("torch", "transformers", "peft", "datasets", "timm", "accelerate", "lanelet2", "ray")


def heavy_imports(code: str) -> list[str]:
    """The HEAVY modules loaded after running ``code`` in a fresh interpreter."""
    probe = f"{code}\nimport sys\nprint('loaded:', *(m for m in {HEAVY!r} if m in sys.modules))"
    r = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    return r.stdout.splitlines()[-1].split()[1:]


def test_library_and_confidence_math_import_no_torch():
    assert heavy_imports("import cleanmap_train, cleanmap_train.cli, cleanmap_train.confidence, "
                         "cleanmap_train.factors") == []


def test_confidence_command_imports_no_torch():
    code = ("from cleanmap_train.cli import main\n"
            "assert main(['confidence', '--lane', '3', '--factor', 'blur_day=1', '--json']) == 0")
    assert heavy_imports(code) == []


def test_top_level_help_imports_no_torch():
    code = ("from cleanmap_train.cli import main\n"
            "try:\n    main(['--help'])\nexcept SystemExit as e:\n    assert e.code == 0")
    assert heavy_imports(code) == []


def test_fusion_library_and_serial_engine_import_no_ray():
    """Ray is an optional extra: only the ray engine imports it."""
    code = ("import cleanmap_train.fusion, cleanmap_train.cli.fusion\n"
            "from cleanmap_train.fusion.engine import run_areas\n"
            "assert [o.result for o in run_areas(abs, [-1, 2], ids=['a', 'b'])] == [1, 2]\n"
            "from cleanmap_train.cli import main\n"
            "try:\n    main(['fusion', 'run', '--help'])\nexcept SystemExit as e:\n    assert e.code == 0")
    assert "ray" not in heavy_imports(code)


#: Parsers that still need torch to build, and why.
LIGHT_PARSERS = list(COMMANDS)


@pytest.mark.parametrize("command", LIGHT_PARSERS)
def test_every_parser_builds_without_heavy_imports(command):
    assert heavy_imports(f"from cleanmap_train.cli import build_parser\nbuild_parser({command!r})") == []


def test_help_lines_are_the_modules_own():
    """``cleanmap --help`` lists COMMANDS' help lines; a registered module shows its own."""
    bare = build_parser().format_help()
    for name in COMMANDS:
        assert build_parser(name).format_help() == bare, name


def test_the_ray_drivers_session_module_imports_nothing_heavy():
    """A Ray driver (``cleanmap score --engine ray``) reads its settings and session from
    ``ray_cluster`` before its actors start: no numpy, no fusion stack, and Ray only for a session."""
    code = ("import cleanmap_train.ray_cluster as rc\n"
            "rc.check_engine('ray', 'auto')\n"
            "assert 'numpy' not in sys.modules and 'cleanmap_train.fusion' not in sys.modules\n")
    assert heavy_imports("import sys\n" + code) == []
