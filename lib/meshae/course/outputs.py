"""The notebooks' committed outputs: execute a notebook in place, and tell which outputs are stale.

A reader on GitHub sees every figure without running anything, because the notebooks are committed executed
(``make run``). Each executed code cell carries the hash of the source it ran (``metadata.meshae.source``), so a
test can tell an output that no longer belongs to its cell (the cell was edited after the run) from a fresh one.

    python -m meshae.course.outputs run notebooks/00_datasets.ipynb ...    # execute, write back in place
    python -m meshae.course.outputs check notebooks/*.ipynb                 # list stale or missing outputs
"""

from __future__ import annotations

import argparse
import hashlib
import os
import sys
from pathlib import Path

import nbformat
from nbclient import NotebookClient
from traitlets.config import Config

KERNEL = "meshae"
STAMP = "meshae"


def source_hash(cell) -> str:
    """A short hash of a cell's source: what the stamp of its outputs records."""
    return hashlib.sha256(cell.source.encode()).hexdigest()[:16]


def stale_cells(nb) -> list[str]:
    """Why each code cell of ``nb`` lacks a fresh output: never executed, or executed from another source."""
    problems = []
    for i, cell in enumerate(nb.cells):
        if cell.cell_type != "code" or not cell.source.strip():
            continue
        stamp = cell.metadata.get(STAMP, {}).get("source")
        if cell.execution_count is None or stamp is None:
            problems.append(f"cell {i} was not executed")
        elif stamp != source_hash(cell):
            problems.append(f"cell {i} was edited after it ran")
    return problems


def execute(path, timeout: int = 1800, kernel: str = KERNEL) -> None:
    """Run the notebook at ``path`` top to bottom in its folder and write it back with its outputs, stamped.

    The kernelspec recorded in the file stays the generic ``python3``, so a reader's Jupyter opens it with any
    Python kernel; the run itself uses the project's ``kernel``.
    """
    path = Path(path)
    nb = nbformat.read(path, as_version=4)
    kernelspec = nb.metadata.get("kernelspec")
    # CurveZMQ where pyzmq has it: ipykernel >= 7.3 warns at every start of a kernel over plain TCP
    config = Config({"KernelManager": {"transport_encryption": "auto"}})
    client = NotebookClient(nb, timeout=timeout, kernel_name=kernel, config=config, record_timing=False,
                            resources={"metadata": {"path": str(path.parent)}})
    client.execute()
    for cell in nb.cells:
        if cell.cell_type == "code":
            cell.metadata[STAMP] = {"source": source_hash(cell)}
    if kernelspec is not None:
        nb.metadata["kernelspec"] = kernelspec
    nb.metadata.pop("widgets", None)        # widget state: large, and a static page cannot use it
    tmp = path.with_name(path.name + ".tmp")
    nbformat.write(nb, tmp)
    os.replace(tmp, path)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m meshae.course.outputs", description=__doc__.splitlines()[0])
    parser.add_argument("action", choices=["run", "check"])
    parser.add_argument("notebooks", nargs="+", type=Path)
    parser.add_argument("--timeout", type=int, default=1800, help="seconds per cell (run)")
    args = parser.parse_args(argv)
    status = 0
    for path in args.notebooks:
        if args.action == "run":
            print(f"executing {path}", flush=True)
            execute(path, args.timeout)
        for problem in stale_cells(nbformat.read(path, as_version=4)):
            print(f"{path}: {problem}", file=sys.stderr)
            status = 1
    return status


if __name__ == "__main__":
    sys.exit(main())
