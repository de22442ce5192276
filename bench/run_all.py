"""Run every benchmark in bench/ one after another (the machine has two cores)."""
import subprocess
import sys
from pathlib import Path

rc = 0
for script in sorted(Path(__file__).parent.glob("bench_*.py")):
    print(f"== {script.name}", flush=True)
    rc |= subprocess.run([sys.executable, str(script)]).returncode
sys.exit(rc)
