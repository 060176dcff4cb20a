"""Importers: a capture made by another tool becomes a p3d session folder.

Each importer is a plain function ``source folder → new session folder`` that never
touches the source and writes the session whole or not at all. :data:`IMPORTERS`
names them for ``p3d import --kind``.
"""

from __future__ import annotations

from pipeline.importers.kamino410 import import_kamino410
from pipeline.importers.slstudio import import_slstudio

#: ``--kind`` name → importer function ``(source, dest, **options) -> dest``.
IMPORTERS = {"kamino410": import_kamino410, "slstudio": import_slstudio}
