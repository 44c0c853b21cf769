"""A trial process prints no `argv[0]=` line per trial: PyBullet's C code prints that
banner to file descriptor 1 at every connect; `sim.world.connect` drops it and passes
anything else printed meanwhile to stderr (real warnings stay visible)."""

from __future__ import annotations

import subprocess
import sys
import textwrap

SCRIPT = textwrap.dedent("""
    import ctypes, os
    from sim import world
    for _ in range(3):
        world.connect().disconnect()
    with world._connect_banner_dropped():
        ctypes.CDLL(None).printf(b"argv[0]=\\nWarning: a real one\\n")  # C stdio, buffered
        os.write(1, b"argv[1]= also dropped\\nand a second\\n")
    print("stdout still works")
""")


def test_connect_banners_are_dropped_and_other_output_reaches_stderr() -> None:
    proc = subprocess.run(
        [sys.executable, "-c", SCRIPT], capture_output=True, text=True, timeout=120, check=True
    )
    assert "argv[" not in proc.stdout + proc.stderr
    assert proc.stdout == "stdout still works\n"
    assert "Warning: a real one\n" in proc.stderr and "and a second\n" in proc.stderr
