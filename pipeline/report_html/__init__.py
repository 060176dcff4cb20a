"""The session report: one self-contained HTML page (``SESSION/report.html``).

- :mod:`.collect` reads the stage stamps and outputs into a typed :class:`~.collect.Summary`;
- :mod:`.figures` draws the pictures (PNG data URIs, inline SVG bar charts);
- :mod:`.accuracy` compares a virtual-rig session with its ground truth;
- :mod:`.layers` measures the layer thickness in the overlaps, before and after fusion;
- :mod:`.viewer` packs the geometry for the page's own WebGL viewer;
- :mod:`.sections` writes each section's HTML;
- :mod:`.page` assembles the one HTML file and writes it atomically;
- :mod:`.browser` finds Chromium for the browser test and the benchmark.

Nothing here computes a stage: the report shows whatever stages have run.
"""

from pipeline.report_html.page import ReportOptions, build_report, write_report

__all__ = ["ReportOptions", "build_report", "write_report"]
