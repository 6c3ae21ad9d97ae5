"""``voxels.npz``: the carved occupancy grid ``reconstruct`` writes and ``plan`` avoids.

A NumPy ``.npz`` archive (no pickle) of the arrays ``schema`` (0-d string), ``occupancy``,
``origin_m`` and ``voxel_m``. Grid index order x, y, z; metres, world (CNC) frame.
"""

from __future__ import annotations

import io
import zipfile
import zlib
from typing import Annotated, Any, ClassVar, Literal

import numpy as np
from pydantic import ConfigDict, Field, PlainSerializer, PlainValidator, WithJsonSchema

from leafprobe.artifacts._base import Artifact
from leafprobe.artifacts._leaves import Vec3
from leafprobe.errors import ArtifactError

__all__ = ["Voxels"]


def _grid(value: Any) -> np.ndarray:
    arr = np.asarray(value)
    if arr.ndim != 3:
        raise ValueError(f"occupancy must be a 3-D array, got {arr.ndim}-D")
    if arr.dtype != bool:
        raise ValueError(f"occupancy must be boolean, got {arr.dtype}")
    return arr


#: A boolean (nx, ny, nz) grid.
Grid = Annotated[
    np.ndarray,
    PlainValidator(_grid),
    PlainSerializer(lambda a: list(a.shape), return_type=list),
    WithJsonSchema({"type": "array", "description": "bool array of shape (nx, ny, nz), index order x, y, z "
                    "(stored as an .npz array; the JSON form is its shape)"}),
]


class Voxels(Artifact):
    """``pointcloud/voxels.npz``, written by ``leafprobe reconstruct``."""

    model_config = ConfigDict(arbitrary_types_allowed=True)

    SCHEMA: ClassVar[str] = "leafprobe.voxels/1"
    FILESET: ClassVar[str] = "pointcloud"
    FILE_ID: ClassVar[str] = "voxels"
    FILENAME: ClassVar[str] = "voxels.npz"
    PRODUCER: ClassVar[str] = "reconstruct"

    schema_: Literal["leafprobe.voxels/1"] = Field("leafprobe.voxels/1", alias="schema", description="File version (a 0-d string array).")
    occupancy: Grid = Field(description="Occupied voxels, bool (nx, ny, nz), index order x, y, z.")
    origin_m: Vec3 = Field(description="Centre of voxel (0, 0, 0), m, world frame.")
    voxel_m: float = Field(gt=0, description="Voxel edge, m.")

    @classmethod
    def decode(cls, raw: bytes, *, where: str, fix: str) -> "Voxels":
        """The grid of an ``.npz`` file's bytes (pickled arrays are refused)."""
        try:
            with np.load(io.BytesIO(raw), allow_pickle=False) as z:
                arrays = {k: z[k] for k in z.files}
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile, zlib.error) as err:
            raise ArtifactError(f"{where} is not a readable .npz archive ({err}); {fix}") from None
        data: dict[str, Any] = {}
        if "schema" in arrays:
            data["schema"] = str(arrays["schema"])
        for key, arr in arrays.items():
            if key == "schema":
                continue
            data[key] = arr if key == "occupancy" else arr.tolist()
        return cls.validate_data(data, where=where, fix=fix)

    def encode(self) -> bytes:
        """The ``.npz`` bytes (compressed)."""
        buf = io.BytesIO()
        np.savez_compressed(buf, schema=np.array(self.SCHEMA), occupancy=self.occupancy,
                            origin_m=np.asarray(self.origin_m, dtype=np.float64), voxel_m=np.float64(self.voxel_m))
        return buf.getvalue()
