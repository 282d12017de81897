# Lint gate run by colcon test: pycodestyle and pyflakes over the package, config in setup.cfg.
from pathlib import Path

from ament_flake8.main import main_with_errors
import pytest


@pytest.mark.flake8
@pytest.mark.linter
def test_flake8():
    package_dir = Path(__file__).resolve().parents[1]
    rc, errors = main_with_errors(argv=['--config', str(package_dir / 'setup.cfg'),
                                        str(package_dir)])
    assert rc == 0, 'Found %d code style errors / warnings:\n' % len(errors) + '\n'.join(errors)
