"""A yes/no validator compiled from our JSON Schemas into Python closures.

jsonschema is the reference (and the source of every error message), but it
interprets the schema keyword by keyword and resolves ``$ref`` through the
referencing registry on each visit: about 3 ms for a look-ahead of 5 tasks x
10 robots. Records flow at the simulator's step rate, so ``records`` first
asks this compiled check, which answers only "valid or not", and runs
jsonschema only to explain a rejection.

Only the keywords our schemas use are supported; ``compile_schema`` raises
``ValueError`` on any other, so a schema edit can never be silently ignored
here. Semantics follow jsonschema with the two rules ``records`` sets: an
integer is a Python ``int`` (not ``bool``, not ``1.0``), and a pattern's final
``$`` means end of string. ``test_msgs.py`` checks that this validator and
jsonschema agree on random valid, mutated and junk documents.
"""
from __future__ import annotations

from typing import Any, Callable, Dict, List

Check = Callable[[Any], bool]

_ANNOTATIONS = {"$schema", "$id", "$defs", "$comment", "title", "description", "examples", "default"}
_SUPPORTED = {
    "type", "enum", "const", "properties", "required", "additionalProperties", "items",
    "minItems", "maxItems", "minLength", "maxLength", "pattern", "minimum", "maximum",
    "maxProperties", "propertyNames", "if", "then", "else", "$ref",
}


def _is_number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


_TYPES: Dict[str, Check] = {
    "object": lambda x: isinstance(x, dict),
    "array": lambda x: isinstance(x, list),
    "string": lambda x: isinstance(x, str),
    "number": _is_number,
    "integer": lambda x: isinstance(x, int) and not isinstance(x, bool),
    "boolean": lambda x: isinstance(x, bool),
    "null": lambda x: x is None,
}


def compile_schema(schema: dict, resolve: Callable[[str, dict], tuple], compile_pattern) -> Check:
    """Compile ``schema`` to ``check(instance) -> bool``.

    ``resolve(ref, base_doc) -> (subschema, its_document)`` looks up a
    ``$ref``; ``compile_pattern(p)`` returns a compiled regex with the
    semantics the reference validator uses.
    """
    return _compile(schema, schema, resolve, compile_pattern)


def _compile(node: Any, doc: dict, resolve, compile_pattern) -> Check:
    if node is True:
        return lambda x: True
    if node is False:
        return lambda x: False
    if not isinstance(node, dict):
        raise ValueError(f"schema node must be an object or boolean, got {node!r}")
    unknown = set(node) - _SUPPORTED - _ANNOTATIONS
    if unknown:
        raise ValueError(f"fast validator does not support keywords {sorted(unknown)}")

    def sub(child):
        return _compile(child, doc, resolve, compile_pattern)

    checks: List[Check] = []
    if "$ref" in node:
        target, target_doc = resolve(node["$ref"], doc)
        checks.append(_compile(target, target_doc, resolve, compile_pattern))
    if "type" in node:
        names = node["type"] if isinstance(node["type"], list) else [node["type"]]
        tests = [_TYPES[n] for n in names]
        checks.append(lambda x, tests=tests: any(t(x) for t in tests))
    for key in ("enum", "const"):
        if key in node:
            allowed = node[key] if key == "enum" else [node[key]]
            if not all(isinstance(a, str) for a in allowed):
                raise ValueError(f"fast validator supports only string {key}, got {allowed!r}")
            allowed_set = frozenset(allowed)
            checks.append(lambda x, s=allowed_set: isinstance(x, str) and x in s)

    # strings
    min_len, max_len = node.get("minLength"), node.get("maxLength")
    regex = compile_pattern(node["pattern"]) if "pattern" in node else None
    if min_len is not None or max_len is not None or regex is not None:
        lo = 0 if min_len is None else min_len
        hi = float("inf") if max_len is None else max_len

        def check_string(x, lo=lo, hi=hi, regex=regex):
            if not isinstance(x, str):
                return True
            return lo <= len(x) <= hi and (regex is None or regex.search(x) is not None)
        checks.append(check_string)

    # numbers
    if "minimum" in node or "maximum" in node:
        lo, hi = node.get("minimum"), node.get("maximum")

        def check_number(x, lo=lo, hi=hi):
            if not _is_number(x):
                return True
            return (lo is None or x >= lo) and (hi is None or x <= hi)
        checks.append(check_number)

    # arrays
    item_check = sub(node["items"]) if "items" in node else None
    if item_check is not None or "minItems" in node or "maxItems" in node:
        lo, hi = node.get("minItems", 0), node.get("maxItems", float("inf"))

        def check_array(x, lo=lo, hi=hi, item_check=item_check):
            if not isinstance(x, list):
                return True
            if not lo <= len(x) <= hi:
                return False
            return item_check is None or all(item_check(v) for v in x)
        checks.append(check_array)

    # objects
    props = {k: sub(v) for k, v in node.get("properties", {}).items()}
    required = tuple(node.get("required", ()))
    additional = node.get("additionalProperties", True)
    if additional not in (True, False):
        raise ValueError("fast validator supports only boolean additionalProperties")
    names_check = sub(node["propertyNames"]) if "propertyNames" in node else None
    max_props = node.get("maxProperties")
    if props or required or additional is False or names_check is not None or max_props is not None:
        def check_object(x, props=props, required=required, closed=additional is False,
                         names_check=names_check, max_props=max_props):
            if not isinstance(x, dict):
                return True
            if max_props is not None and len(x) > max_props:
                return False
            for key in required:
                if key not in x:
                    return False
            for key, value in x.items():
                check = props.get(key)
                if check is None:
                    if closed:
                        return False
                elif not check(value):
                    return False
                if names_check is not None and not names_check(key):
                    return False
            return True
        checks.append(check_object)

    if "if" in node:
        cond = sub(node["if"])
        then = sub(node["then"]) if "then" in node else (lambda x: True)
        other = sub(node["else"]) if "else" in node else (lambda x: True)
        checks.append(lambda x: then(x) if cond(x) else other(x))
    elif "then" in node or "else" in node:
        pass  # without "if", then/else are ignored (as in the specification)

    if not checks:
        return lambda x: True
    if len(checks) == 1:
        return checks[0]
    return lambda x: all(c(x) for c in checks)
