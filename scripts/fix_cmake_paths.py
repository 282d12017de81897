#!/usr/bin/env python3
"""Rewrite the wheel build machine's paths in the ROS 2 wheels' CMake export files.

The ros-jazzy-* wheels ship CMake files (<prefix>/share/*/cmake/*.cmake) that still name
/opt/python/cp311-cp311/include/python3.11 and that machine's numpy include dir. CMake then
fails with "Imported target ... includes non-existent path". This points them at the running
interpreter's include dir and numpy.get_include(). Idempotent: files already fixed are left
untouched, so it is cheap to run after every install.
"""

from __future__ import annotations

import argparse
import glob
import os
import sys
import sysconfig

WHEEL_PYTHON_INCLUDE = '/opt/python/cp311-cp311/include/python3.11'
WHEEL_NUMPY_INCLUDE = '/opt/python/cp311-cp311/lib/python3.11/site-packages/numpy/_core/include'


def fix_prefix(prefix: str) -> tuple[int, int]:
    """Return (files scanned, files rewritten) under prefix/share/*/cmake."""
    import numpy

    replacements = {
        # numpy first: the python include string is not a prefix of it, but keep the order
        # explicit so a future overlap cannot corrupt the longer path.
        WHEEL_NUMPY_INCLUDE: numpy.get_include(),
        WHEEL_PYTHON_INCLUDE: sysconfig.get_paths()['include'],
    }
    scanned = rewritten = 0
    for path in glob.glob(os.path.join(prefix, 'share', '*', 'cmake', '*.cmake')):
        scanned += 1
        with open(path, encoding='utf-8') as f:
            text = f.read()
        new = text
        for old, repl in replacements.items():
            new = new.replace(old, repl)
        if new != text:
            with open(path, 'w', encoding='utf-8') as f:
                f.write(new)
            rewritten += 1
    return scanned, rewritten


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--prefix', default=sys.prefix,
                        help='install prefix holding share/ (default: this interpreter\'s venv)')
    args = parser.parse_args()
    scanned, rewritten = fix_prefix(args.prefix)
    print(f'fix_cmake_paths: {rewritten} of {scanned} CMake files rewritten under {args.prefix}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
