"""``/v1/meshes``: upload a part mesh once, name it in jobs as ``part.mesh_id``.

Uploads are parsed by our own STL/OBJ parsers (:func:`engine.mesh.load_mesh`), never handed to
Assimp, in the document sandbox (:mod:`service.sandbox`: a separate process with memory and time
limits), and must hold at most 200 000 triangles. The same bytes from the same API key give the
same id.
"""

from __future__ import annotations

from typing import Annotated, Literal

from fastapi import APIRouter, Depends, File, Form, Path, Request, Response, UploadFile

from service.api.auth import Tenant
from service.api.context import Context, root_path
from service.api.media_types import require_multipart
from service.api.problems import ProblemError, invalid_input, problem_responses
from service.api.resources import MeshResource, mesh_resource
from service.api.sandboxed import run_sandboxed

router = APIRouter(prefix="/v1/meshes", tags=["meshes"])

#: Most triangles an uploaded mesh may have (the same cap as an inline job mesh).
MAX_TRIANGLES = 200_000

_MESH_LINKS = {
    "GetMesh": {"operationId": "getMesh", "parameters": {"mesh_id": "$response.body#/id"}}
}

MeshFormat = Literal["stl", "obj"]
MeshUnits = Literal["m", "mm", "cm", "in"]


def detect_format(filename: str | None, data: bytes) -> MeshFormat | None:
    """The format of an upload: from the file name's extension, else from its bytes (a binary
    STL is 84 + 50 n bytes for the n its header announces, an ASCII one begins with ``solid``,
    an OBJ has ``v`` lines); None when neither tells."""
    name = (filename or "").lower()
    if name.endswith(".stl"):
        return "stl"
    if name.endswith(".obj"):
        return "obj"
    if len(data) >= 84 and len(data) == 84 + 50 * int.from_bytes(data[80:84], "little"):
        return "stl"
    head = data[:4096].lstrip()
    if head[:5].lower() == b"solid":
        return "stl"
    if any(line.lstrip().startswith(b"v ") for line in head.splitlines()):
        return "obj"
    return None


def _field_of(error_field: str) -> str:
    """Name the form field of a :func:`load_mesh` error (``file.units`` -> ``units``)."""
    for suffix in ("units", "format"):
        if error_field.endswith("." + suffix):
            return suffix
    return "file"


@router.post(
    "",
    operation_id="uploadMesh",
    summary="Upload a part mesh (STL or OBJ)",
    status_code=201,
    response_model=MeshResource,
    responses={
        201: {
            "description": "Stored; `id` is what jobs give as `part.mesh_id`.",
            "links": _MESH_LINKS,
            "headers": {
                "Location": {"description": "URL of the mesh.", "schema": {"type": "string"}}
            },
        },
        200: {
            "description": "The same bytes were uploaded before; the stored mesh.",
            "model": MeshResource,
            "links": _MESH_LINKS,
        },
        **problem_responses(
            400,
            401,
            413,
            415,
            422,
            503,
            s422="The file does not parse as the format, has more than 200 000 triangles, "
            "non-finite coordinates or only degenerate triangles (field `file`), or the format "
            "cannot be told (field `format`).",
        ),
    },
)
def upload_mesh(
    request: Request,
    response: Response,
    ctx: Context,
    tenant: Tenant,
    _media_type: Annotated[None, Depends(require_multipart)],
    file: Annotated[
        UploadFile, File(description="The mesh file: binary or ASCII STL, or Wavefront OBJ.")
    ],
    units: Annotated[
        MeshUnits,
        Form(
            description="Length unit of the file's coordinates (default 'mm', the usual CAD "
            "export, as for a mesh inlined in a job)."
        ),
    ] = "mm",
    format: Annotated[
        MeshFormat | None,
        Form(description="File format; default: from the file name, else from the content."),
    ] = None,
) -> MeshResource:
    """Parse the file with the service's own parsers, convert to metres for the bounding box,
    and store the original bytes with their units. Upload a large part once and name it in jobs
    as `part.mesh_id` instead of inlining it as base64."""
    data = file.file.read()
    fmt = format or detect_format(file.filename, data)
    if fmt is None:
        raise invalid_input(
            [
                {
                    "field": "format",
                    "message": "cannot tell the format from the file name or its "
                    "content; give format=stl or format=obj",
                }
            ],
            what="mesh",
        )
    info = run_sandboxed(
        ctx.sandbox,
        "mesh",
        {"format": fmt, "units": units, "max_triangles": MAX_TRIANGLES, "field": "file"},
        data,
        field="file",
        what="mesh",
        rename=_field_of,
    )
    lo, hi = info["bbox_min"], info["bbox_max"]
    record, created = ctx.store.put_mesh(
        tenant,
        data,
        format=fmt,
        units=units,
        triangles=int(info["triangles"]),
        bbox_min=(float(lo[0]), float(lo[1]), float(lo[2])),
        bbox_max=(float(hi[0]), float(hi[1]), float(hi[2])),
        warnings=[str(w) for w in info.get("warnings", [])],
    )
    response.status_code = 201 if created else 200
    response.headers["Location"] = f"{root_path(request)}/v1/meshes/{record.id}"
    return mesh_resource(record)


@router.get(
    "/{mesh_id}",
    operation_id="getMesh",
    summary="Get an uploaded mesh's metadata",
    response_model=MeshResource,
    responses=problem_responses(401, 404, 503),
)
def get_mesh(
    ctx: Context,
    tenant: Tenant,
    mesh_id: Annotated[str, Path(description="The mesh's id, as returned by uploadMesh.")],
) -> MeshResource:
    """Id, SHA-256, format, units, triangle count, bounding box (metres) and size."""
    record = ctx.store.get_mesh(tenant, mesh_id)
    if record is None:
        raise ProblemError(
            404,
            f"mesh '{mesh_id}' not found (meshes belong to the API key that uploaded them)",
            slug="not-found",
            title="Not found",
        )
    return mesh_resource(record)


__all__ = ["detect_format", "router"]
