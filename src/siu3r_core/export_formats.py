"""The names of the export formats, in the order ``siu3r export`` lists them. Only names, no torch: the CLI's
``--help`` shows them without loading the exporters (``export.EXPORTERS`` maps each to its exporter, in this
order; tests/test_cli_startup.py keeps the two equal)."""

FORMATS = ("ply", "ply-dc", "instances", "points", "colmap", "nerfstudio", "mesh", "instance-meshes")
