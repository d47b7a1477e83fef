"""dynarm.tools: loading recorded runs, statistics, tables, figures, replay and export (installed from the
repository's tools/ folder as ``dynarm.tools``)."""
