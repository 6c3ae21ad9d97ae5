"""The base of every artifact model: a ``schema`` version, strict fields, one-line errors.

A pipeline file carries ``"schema": "leafprobe.<kind>/<version>"``. Reading checks the family and
the version before the fields: a file written before the field existed (no ``schema``: version 0)
is migrated by the model's :meth:`Artifact.migrate`; a newer or unknown version, a file of another
kind or a field the model does not know is refused with one :class:`~leafprobe.errors.ArtifactError`
line naming the file and the fix.
"""

from __future__ import annotations

import json
from typing import Any, ClassVar

from pydantic import BaseModel, ConfigDict, ValidationError

from leafprobe._json import json_default
from leafprobe.errors import ArtifactError

__all__ = ["Artifact", "Record", "jsonable", "parse_schema", "first_error"]


class Record(BaseModel):
    """A part of an artifact: unknown fields are refused (``extra="forbid"``)."""

    model_config = ConfigDict(extra="forbid", populate_by_name=True, ser_json_inf_nan="null")


class Artifact(Record):
    """A whole pipeline file with a ``schema`` version.

    Subclasses set the class variables and declare ``schema_`` (alias ``schema``) as a literal of
    :attr:`SCHEMA`.
    """

    #: ``"leafprobe.<kind>/<version>"``, the version this model writes.
    SCHEMA: ClassVar[str]
    #: Fileset and file id of the file in a scan (``""`` when it lives elsewhere).
    FILESET: ClassVar[str] = ""
    FILE_ID: ClassVar[str] = ""
    #: File name as the documentation names it.
    FILENAME: ClassVar[str] = ""
    #: The command that writes the file (for the fix of an error message).
    PRODUCER: ClassVar[str] = ""

    @classmethod
    def migrate(cls, data: Any, version: int) -> Any:
        """Turn the content of an older ``version`` into the current one (version 0 = no ``schema``).

        The default knows version 0 of a JSON object: the fields were the same, only ``schema``
        was missing. Subclasses whose older files differ override this.
        """
        if version == 0 and isinstance(data, dict):
            return {"schema": cls.SCHEMA, **data}
        return data

    @classmethod
    def validate_data(cls, data: Any, *, where: str, fix: str) -> "Artifact":
        """The model of already-parsed JSON ``data`` (migrated when older).

        Parameters
        ----------
        data : object
            The parsed file.
        where : str
            What to call the file in a message (its path).
        fix : str
            What the user should do (ends the message).

        Raises
        ------
        ArtifactError
            A newer or unknown version, a file of another kind, or a field that does not fit.
        """
        family, version = parse_schema(cls.SCHEMA)
        found = data.get("schema") if isinstance(data, dict) else None
        if found is None:
            data = cls.migrate(data, 0)
        else:
            try:
                got_family, got_version = parse_schema(found)
            except ValueError:
                raise ArtifactError(f"{where}: schema {found!r} is not of the form 'leafprobe.<kind>/<n>'; {fix}") from None
            if got_family != family:
                raise ArtifactError(f"{where} is a '{got_family}' file, not '{family}'; {fix}")
            if got_version > version:
                raise ArtifactError(f"{where} has schema '{found}', newer than this leafprobe reads ('{cls.SCHEMA}'); "
                                    "upgrade leafprobe, or " + fix)
            if got_version < version:
                data = cls.migrate(data, got_version)
        try:
            return cls.model_validate(data)
        except ValidationError as err:
            raise ArtifactError(f"{where} does not follow '{cls.SCHEMA}' ({first_error(err)}); {fix}") from None

    @classmethod
    def decode(cls, raw: bytes, *, where: str, fix: str) -> "Artifact":
        """The model of a file's bytes (JSON); see :meth:`validate_data`."""
        try:
            data = json.loads(raw)
        except (ValueError, UnicodeDecodeError) as err:
            raise ArtifactError(f"{where} is not valid JSON ({err}); {fix}") from None
        return cls.validate_data(data, where=where, fix=fix)

    def encode(self) -> bytes:
        """The file's bytes: indented UTF-8 JSON (NaN and infinities as ``null``)."""
        return self.model_dump_json(by_alias=True, indent=2).encode("utf-8")


def parse_schema(schema: str) -> tuple[str, int]:
    """``"leafprobe.plan/1"`` -> ``("leafprobe.plan", 1)``; ValueError when malformed.

    Parameters
    ----------
    schema : str
        A file's ``schema`` value.
    """
    family, sep, version = str(schema).rpartition("/")
    if not sep or not family.startswith("leafprobe.") or not version.isdigit():
        raise ValueError(f"malformed schema {schema!r}")
    return family, int(version)


def first_error(err: ValidationError) -> str:
    """The first problem of a validation error on one line: ``field.path: message (and N more)``."""
    errors = err.errors(include_url=False)
    e = errors[0]
    loc = ".".join(str(p) for p in e["loc"]) or "(top level)"
    more = f" and {len(errors) - 1} more" if len(errors) > 1 else ""
    return f"{loc}: {e['msg']}{more}"


def jsonable(data: Any) -> Any:
    """``data`` as plain JSON values (numpy scalars and arrays to Python, paths to strings).

    Parameters
    ----------
    data : object
        Anything :func:`json.dumps` can write with leafprobe's defaults.
    """
    return json.loads(json.dumps(data, default=json_default))
