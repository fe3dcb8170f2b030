"""Regenerate ``policy_pb2.py`` / ``policy_pb2_grpc.py`` from ``policy.proto``.

    python -m remac_ft.deploy.regen            # rewrite the committed modules
    python -m remac_ft.deploy.regen --out DIR  # write them under DIR (the test compares)

The generated modules are committed so that serving needs only grpcio and protobuf at run
time; grpcio-tools (the ``test`` extra) is needed only here.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
from pathlib import Path

PACKAGE_DIR = Path(__file__).resolve().parent
ROOT = PACKAGE_DIR.parent.parent
PROTO = "remac_ft/deploy/policy.proto"
OUTPUTS = ("policy_pb2.py", "policy_pb2_grpc.py")


def generate(out_root: Path) -> list[Path]:
    """Run protoc with the repository root as include path (so the grpc module imports
    ``remac_ft.deploy.policy_pb2``); returns the written files under ``out_root``."""
    from grpc_tools import protoc

    out_root.mkdir(parents=True, exist_ok=True)
    rc = protoc.main(["grpc_tools.protoc", f"-I{ROOT}", f"--python_out={out_root}",
                      f"--grpc_python_out={out_root}", str(ROOT / PROTO)])
    if rc != 0:
        raise RuntimeError(f"protoc failed on {PROTO} (exit {rc})")
    return [out_root / "remac_ft" / "deploy" / name for name in OUTPUTS]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=None, help="write under this directory instead")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        files = generate(Path(tmp))
        dest = args.out or PACKAGE_DIR
        dest.mkdir(parents=True, exist_ok=True)
        for f in files:
            shutil.copyfile(f, dest / (f.name + ".tmp"))
            (dest / (f.name + ".tmp")).replace(dest / f.name)
            print(dest / f.name)
    return 0


if __name__ == "__main__":
    sys.exit(main())
