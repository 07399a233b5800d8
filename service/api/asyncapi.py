"""The AsyncAPI 3 document of `WS /v1/devices/{serial}/stream`, generated from the message
models of service.schemas.stream (served at `/asyncapi.json`).

The document describes the service: it *receives* the client's messages and *sends* its
answers. Binary frames are `application/octet-stream` messages whose layout is given in
their description and, for tools, in `x-layout`; the close codes are in `x-close-codes`.
Two servers speak it: the API port (`api`) and, when the process runs one, the data plane
(`dataPlane`, service.dataplane), the same channel on its own port.
"""

from __future__ import annotations

import copy
import functools
from typing import Any

from pydantic import BaseModel

from service.schemas.stream import (
    BINARY_CLIENT_COLUMNS,
    BINARY_HEADER,
    BINARY_LAYOUT,
    BINARY_ROW_ITEM,
    BINARY_SERVER_COLUMNS,
    CLOSE_MEANINGS,
    CompensatedMessage,
    ErrorMessage,
    FlushMessage,
    ModelMessage,
    ReadyMessage,
    SamplesMessage,
    StartMessage,
    StopMessage,
)

ADDRESS = "/v1/devices/{serial}/stream"
SCHEMA_REF = "#/components/schemas/{model}"

#: name → (model, summary), in the order of a stream's life.
CLIENT_MESSAGES: dict[str, tuple[type[BaseModel], str]] = {
    "start": (StartMessage, "open the stream (the first message, text)"),
    "samples": (SamplesMessage, "a JSON data frame"),
    "flush": (FlushMessage, "ask for what is held back"),
    "stop": (StopMessage, "flush, then the server closes 1000"),
}
SERVER_MESSAGES: dict[str, tuple[type[BaseModel], str]] = {
    "ready": (ReadyMessage, "the stream is open"),
    "compensated": (CompensatedMessage, "the answer to a JSON data frame or a flush"),
    "model": (
        ModelMessage,
        "the stream switched to a newly activated version, or (with `detail`) stays on its own",
    ),
    "error": (ErrorMessage, "why the stream closes (then the close code)"),
}


def _layout(columns: list[str]) -> dict[str, Any]:
    return {
        "layout": BINARY_LAYOUT,
        "header": BINARY_HEADER,
        "rows": {"struct": BINARY_ROW_ITEM, "columns": columns},
    }


def _binary(summary: str, columns: list[str]) -> dict[str, Any]:
    return {
        "name": "binary",
        "summary": summary,
        "contentType": "application/octet-stream",
        "description": (
            f"A binary WebSocket frame (layout {BINARY_LAYOUT}, `ready.binary_layout`): a "
            "little-endian uint64 `seq`, uint16 column count, uint16 0, then rows of "
            f"little-endian float64 [{', '.join(columns)}], as many values a row as the count "
            "says. A client frame whose count is not len(ready.columns_in), whose reserved "
            "uint16 is not 0 or whose rows are not whole is refused (close 1007): a row's "
            "width is never guessed from the byte count."
        ),
        "payload": {"type": "string", "format": "binary"},
        "x-layout": _layout(columns),
    }


def _message(name: str, model: type[BaseModel], summary: str) -> dict[str, Any]:
    return {
        "name": name,
        "summary": summary,
        "contentType": "application/json",
        "description": (model.__doc__ or "").strip(),
        "payload": {"$ref": SCHEMA_REF.format(model=model.__name__)},
    }


def _schemas() -> dict[str, Any]:
    schemas: dict[str, Any] = {}
    for model, _ in (*CLIENT_MESSAGES.values(), *SERVER_MESSAGES.values()):
        schema = model.model_json_schema(ref_template=SCHEMA_REF, mode="serialization")
        schemas.update(schema.pop("$defs", {}))
        schemas[model.__name__] = schema
    return schemas


def _ref(name: str) -> dict[str, str]:
    return {"$ref": f"#/channels/stream/messages/{name}"}


@functools.cache
def _document() -> dict[str, Any]:
    messages = {
        **{n: _message(n, m, s) for n, (m, s) in CLIENT_MESSAGES.items()},
        "binaryFrame": _binary("a binary data frame", BINARY_CLIENT_COLUMNS),
        **{n: _message(n, m, s) for n, (m, s) in SERVER_MESSAGES.items()},
        "binaryAnswer": _binary(
            "the answer to a binary data frame or a flush", BINARY_SERVER_COLUMNS
        ),
    }
    channel = {
        "address": ADDRESS,
        "title": "Compensation stream",
        "description": (
            "Frame-by-frame compensation for one device (docs/api.md, Compensation). The client "
            "sends `start`, the server answers `ready`; then every data frame (JSON "
            "`samples`, or binary when `start.format` is binary) is answered in order. The "
            "key goes in the `Authorization: Bearer` header of the upgrade request or, for "
            "browsers, in `start.token` (scope `stream`)."
        ),
        "parameters": {"serial": {"description": "the device's serial number"}},
        "messages": {name: {"$ref": f"#/components/messages/{name}"} for name in messages},
        "bindings": {
            "ws": {
                "method": "GET",
                "headers": {
                    "type": "object",
                    "properties": {
                        "Authorization": {"type": "string", "pattern": "^Bearer .+$"},
                    },
                },
                "bindingVersion": "0.1.0",
            }
        },
        "x-close-codes": {str(int(code)): meaning for code, meaning in CLOSE_MEANINGS.items()},
    }
    channel_ref = {"$ref": "#/channels/stream"}
    operations = {
        "openStream": {
            "action": "receive",
            "channel": channel_ref,
            "summary": "open a stream",
            "messages": [_ref("start")],
            "reply": {"channel": channel_ref, "messages": [_ref("ready"), _ref("error")]},
        },
        "compensateFrame": {
            "action": "receive",
            "channel": channel_ref,
            "summary": "compensate a data frame; answered in order",
            "messages": [_ref("samples"), _ref("binaryFrame")],
            "reply": {
                "channel": channel_ref,
                "messages": [_ref("compensated"), _ref("binaryAnswer"), _ref("error")],
            },
        },
        "flushStream": {
            "action": "receive",
            "channel": channel_ref,
            "summary": "send what is held back",
            "messages": [_ref("flush")],
            "reply": {
                "channel": channel_ref,
                "messages": [_ref("compensated"), _ref("binaryAnswer")],
            },
        },
        "stopStream": {
            "action": "receive",
            "channel": channel_ref,
            "summary": "flush and close 1000",
            "messages": [_ref("stop")],
        },
        "announceModel": {
            "action": "send",
            "channel": channel_ref,
            "summary": "the stream follows a newly activated version, or says why it cannot",
            "messages": [_ref("model")],
        },
        "reportError": {
            "action": "send",
            "channel": channel_ref,
            "summary": "a fault, before the close code",
            "messages": [_ref("error")],
        },
    }
    return {
        "asyncapi": "3.0.0",
        "info": {
            "title": "driftcomp stream",
            "version": "1.0.0",
            "description": "The WebSocket protocol of the driftcomp service; its HTTP API is "
            "described by `/openapi.json`.",
        },
        "defaultContentType": "application/json",
        "channels": {"stream": channel},
        "operations": operations,
        "components": {"messages": messages, "schemas": _schemas()},
    }


#: The servers of the document, by name: what each one is for.
SERVERS = {
    "api": "the API port: the stream beside the HTTP API (browsers, the dashboard, simple clients)",
    "dataPlane": "the data plane: the stream alone on its own port, the same protocol, for "
    "fleets (behind the balancer, the stream's path reaches it on the balancer's port)",
}


def asyncapi_document(
    host: str | None = None, secure: bool = False, stream_port: int | None = None
) -> dict[str, Any]:
    """The document; with `host` (as in `127.0.0.1:8000`), a server entry for it, and with
    `stream_port` one for the data plane on that port of the same host."""
    document = copy.deepcopy(_document())
    if host:
        protocol = "wss" if secure else "ws"
        servers = {"api": {"host": host, "protocol": protocol, "description": SERVERS["api"]}}
        if stream_port:
            name = host.rsplit(":", 1)[0] if not host.endswith("]") else host
            servers["dataPlane"] = {
                "host": f"{name}:{stream_port}",
                "protocol": protocol,
                "description": SERVERS["dataPlane"],
            }
        document["servers"] = servers
        for channel in document["channels"].values():
            channel["servers"] = [{"$ref": f"#/servers/{name}"} for name in servers]
    return document
