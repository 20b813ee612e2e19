"""MkDocs hooks: the HTTP and WebSocket reference, generated from the server's OpenAPI document at
build time (offline: the app is built, never served), and the document itself as ``openapi.json``."""

from __future__ import annotations

import json
from functools import cache
from typing import Any

MARKER = "<!-- pliant:openapi -->"


@cache
def document() -> dict[str, Any]:
    from pliant.server.settings import Settings
    from pliant.web.app import create_app, openapi_with_snapshot

    token = "docs-build-token-0000"
    s = Settings(port=0, token=token, ui=False, record_dir="", state_dir="")
    return openapi_with_snapshot(create_app(s, token))


def _anchor(name: str) -> str:
    return f"schema-{name.lower()}"


def _type(p: dict[str, Any]) -> str:
    """A schema property's type, in a few words (links to the named schemas)."""
    if "$ref" in p:
        name = p["$ref"].rsplit("/", 1)[-1]
        return f"[{name}](#{_anchor(name)})"
    for key in ("anyOf", "oneOf"):
        if key in p:
            return " or ".join(_type(x) for x in p[key])
    if "allOf" in p and len(p["allOf"]) == 1:
        return _type(p["allOf"][0])
    if "enum" in p:
        return " \\| ".join(f"`{json.dumps(v)}`" for v in p["enum"])
    if "const" in p:
        return f"`{json.dumps(p['const'])}`"
    t = p.get("type", "any")
    if t == "array":
        if "prefixItems" in p:
            return "[" + ", ".join(_type(x) for x in p["prefixItems"]) + "]"
        return f"array of {_type(p.get('items', {}))}"
    if t == "object" and isinstance(p.get("additionalProperties"), dict):
        return f"object of {_type(p['additionalProperties'])}"
    return str(t)


def _cell(text: str) -> str:
    return " ".join(str(text).split()).replace("|", "\\|")


def _response_schema(op: dict[str, Any], status: str) -> str:
    r = op.get("responses", {}).get(status, {})
    sch = r.get("content", {}).get("application/json", {}).get("schema")
    return _type(sch) if sch else ""


def reference() -> str:
    doc = document()
    out = ["## Routes", ""]
    for path, ops in doc["paths"].items():
        for method, op in ops.items():
            out.append(f"### `{method.upper()} {path}`")
            out.append("")
            if op.get("description") or op.get("summary"):
                out += [" ".join(str(op.get("description") or op.get("summary")).split()), ""]
            params = [p for p in op.get("parameters", []) if p.get("in") in ("query", "path")]
            if params:
                out.append(
                    "Parameters: "
                    + ", ".join(f"`{p['name']}` ({p['in']}, {_type(p.get('schema', {}))})" for p in params)
                    + "."
                )
                out.append("")
            body = op.get("requestBody", {}).get("content", {}).get("application/json", {}).get("schema")
            if body:
                out += [f"Body: {_type(body)}.", ""]
            ok = next((s for s in ("200", "201") if s in op.get("responses", {})), "")
            if ok and _response_schema(op, ok):
                out += [f"Answer ({ok}): {_response_schema(op, ok)}.", ""]
    out += ["## Schemas", "", "Every field, with its unit, frame and meaning.", ""]
    for name in sorted(doc["components"]["schemas"]):
        sch = doc["components"]["schemas"][name]
        out.append(f"### {name} {{#{_anchor(name)}}}")
        out.append("")
        if sch.get("description"):
            out += [" ".join(sch["description"].split()), ""]
        props = sch.get("properties") or {}
        if props:
            req = set(sch.get("required", []))
            out += ["| field | type | description |", "|---|---|---|"]
            for f, p in props.items():
                mark = "" if f in req else " (optional)"
                out.append(f"| `{f}`{mark} | {_cell(_type(p))} | {_cell(p.get('description', ''))} |")
            out.append("")
    return "\n".join(out)


def on_files(files: Any, config: Any) -> Any:
    from mkdocs.structure.files import File

    files.append(File.generated(config, "openapi.json", content=json.dumps(document(), indent=1)))
    return files


def on_page_markdown(markdown: str, page: Any, config: Any, files: Any) -> str:
    if MARKER in markdown:
        return markdown.replace(MARKER, reference())
    return markdown
