"""One report: python reports/make_report.py KIND MODEL OUT.html [--data FILE] [--spec FILE]."""

import argparse

from idworkbench.app.report import KINDS, standard_report

if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("kind", choices=KINDS)
    p.add_argument("model")
    p.add_argument("out")
    p.add_argument("--data")
    p.add_argument("--spec")
    a = p.parse_args()
    print(standard_report(a.kind, a.model, data=a.data, spec=a.spec).write(a.out).resolve())
