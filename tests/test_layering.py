"""Module ownership rules that keep each format and each job in one place (issue #15)."""

import ast
from pathlib import Path

CORE = Path(__file__).resolve().parents[1] / "src" / "siu3r_core"

# calls that read or write files (methods or functions, by name)
FILE_IO_CALLS = {
    "open",
    "read_text",
    "write_text",
    "read_bytes",
    "write_bytes",
    "imread",
    "imwrite",
    "save",
    "load",
    "savez",
    "savez_compressed",
    "write_text_atomic",
    "write_bytes_atomic",
    "mkdir",
}


def _file_io(path: Path) -> list[str]:
    tree = ast.parse(path.read_text())
    found = []
    for node in ast.walk(tree):
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            mod = (node.module or "") if isinstance(node, ast.ImportFrom) else ""
            names = [a.name for a in node.names]
            if "pathlib" in names or mod == "pathlib" or "atomic" in mod:
                found.append(f"{path.name}:{node.lineno} imports {mod or names}")
        elif isinstance(node, ast.Call):
            fn = node.func
            name = fn.attr if isinstance(fn, ast.Attribute) else fn.id if isinstance(fn, ast.Name) else ""
            if name in FILE_IO_CALLS:
                found.append(f"{path.name}:{node.lineno} calls {name}")
    return found


def test_metrics_do_maths_not_file_io():
    offenders = [hit for p in sorted((CORE / "metrics").glob("*.py")) for hit in _file_io(p)]
    assert not offenders, offenders


def test_the_checker_sees_file_io():
    # a module that does I/O is caught (so the test above cannot pass vacuously)
    assert any("calls write_bytes_atomic" in h for h in _file_io(CORE / "prediction_dirs.py"))
