"""Export a session (JSON: everything to reanalyse or re-import it; CSV: a zip of 5 tables)
and import a JSON export as a new session.

This module gathers the public names of the modules that do each job:

- `app.services.export_format`: the format's name, its row columns, `ExportFormatError`;
- `app.services.export_json`: the JSON export, `export_session` (what it holds is described
  there; tokens and file paths are never exported);
- `app.services.export_csv`: the CSV zip, `export_csv_zip`;
- `app.services.session_import`: the import, `import_session`, and `simulations_to_queue`
  (a new session with new ids and raters without tokens; no file paths are taken, done
  trials are re-simulated by `app.services.restoring`).
"""

from __future__ import annotations

from app.services.export_csv import export_csv_zip
from app.services.export_format import FORMAT, ExportFormatError
from app.services.export_json import export_session
from app.services.session_import import import_session, simulations_to_queue

__all__ = [
    "FORMAT",
    "ExportFormatError",
    "export_csv_zip",
    "export_session",
    "import_session",
    "simulations_to_queue",
]
