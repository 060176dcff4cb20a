"""Per-view accuracy of a simulated session's clouds against its ground truth.

    .venv/bin/python -m bench.accuracy SESSION

prints :func:`capture.sim.accuracy.cloud_accuracy`'s rows (the measurement lives in the
package: the tests and the report check it too).
"""

from __future__ import annotations

import sys
from pathlib import Path

from capture.sim.accuracy import cloud_accuracy

if __name__ == "__main__":
    for r in cloud_accuracy(Path(sys.argv[1])):
        print(r)
