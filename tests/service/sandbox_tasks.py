"""Tasks for the document sandbox's own tests: what a hostile document can make a parser do."""

from __future__ import annotations

import ctypes
import time
from typing import Any

from engine.errors import InvalidJob


def echo(args: dict[str, Any], blob: bytes | None) -> dict[str, Any]:
    print("noise on stdout must not reach the wire")
    return {"args": args, "blob_length": None if blob is None else len(blob)}


def segfault(args: dict[str, Any], blob: bytes | None) -> dict[str, Any]:
    ctypes.string_at(0)
    return {}


def spin(args: dict[str, Any], blob: bytes | None) -> dict[str, Any]:
    while True:
        pass


def sleep(args: dict[str, Any], blob: bytes | None) -> dict[str, Any]:
    time.sleep(float(args["seconds"]))
    return {"slept": args["seconds"]}


def hog(args: dict[str, Any], blob: bytes | None) -> dict[str, Any]:
    chunks = [bytearray(64 * 1024 * 1024) for _ in range(int(args["chunks"]))]
    return {"held": len(chunks)}


def refuse(args: dict[str, Any], blob: bytes | None) -> dict[str, Any]:
    raise InvalidJob("urdf", "not a robot")


def pid(args: dict[str, Any], blob: bytes | None) -> dict[str, Any]:
    import os

    return {"pid": os.getpid()}


TASKS = {
    "echo": echo,
    "segfault": segfault,
    "spin": spin,
    "sleep": sleep,
    "hog": hog,
    "refuse": refuse,
    "pid": pid,
}
