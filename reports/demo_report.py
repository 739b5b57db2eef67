"""The end-to-end demonstration's report: python reports/demo_report.py [OUT_DIR]."""

import sys
from pathlib import Path

from idworkbench.app.demo import run

if __name__ == "__main__":
    run(Path(sys.argv[1] if len(sys.argv) > 1 else "demo-output"))
