"""A yes/no validator compiled from our JSON Schemas into Python code.

jsonschema is the reference (and the source of every error message), but it
interprets the schema keyword by keyword and resolves ``$ref`` through the
referencing registry on each visit: about 3 ms for a look-ahead of 5 tasks x
10 robots. Records flow at the simulator's step rate, so ``records`` first
asks this compiled check, which answers only "valid or not", and runs
jsonschema only to explain a rejection.

The check is generated Python source, one function per schema with every
``$ref`` inlined: straight-line type tests and comparisons that return False
at the first failure, a ``for`` loop per array. (A first version composed one
closure per keyword; a look-ahead of 100 robots then took ~1.7 ms to check,
most of the in-process decision time at that fleet size.)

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


def compile_schema(schema: dict, resolve: Callable[[str, dict], tuple], compile_pattern) -> Check:
    """Compile ``schema`` to ``check(instance) -> bool``.

    ``resolve(ref, base_doc) -> (subschema, its_document)`` looks up a
    ``$ref``; ``compile_pattern(p)`` returns a compiled regex with the
    semantics the reference validator uses.
    """
    return _Generator(resolve, compile_pattern).function(schema, schema)


# Python expressions testing variable {x} for each JSON type (bool is not a number,
# 1.0 is not an integer); the exact-type tests first, since decoded JSON has only those.
_TYPE_EXPR: Dict[str, str] = {
    "object": "isinstance({x}, dict)",
    "array": "isinstance({x}, list)",
    "string": "isinstance({x}, str)",
    "number": "(type({x}) is float or type({x}) is int or "
              "(isinstance({x}, (int, float)) and not isinstance({x}, bool)))",
    "integer": "(type({x}) is int or (isinstance({x}, int) and not isinstance({x}, bool)))",
    "boolean": "({x} is True or {x} is False)",
    "null": "{x} is None",
}

#: Deepest block nesting emitted inline; deeper array items become a helper function
#: (CPython refuses more than 20 statically nested blocks).
_MAX_INLINE_DEPTH = 12


class _Generator:
    """Writes one Python function per schema (plus helpers for ``if`` conditions and deep
    array items): straight-line tests that ``return False`` at the first failure."""

    def __init__(self, resolve, compile_pattern):
        self.resolve = resolve
        self.compile_pattern = compile_pattern
        self.namespace: Dict[str, Any] = {"_MISSING": _MISSING}
        self.sources: List[str] = []
        self.n_names = 0

    def _name(self, prefix: str) -> str:
        self.n_names += 1
        return f"{prefix}{self.n_names}"

    def _const(self, value) -> str:
        name = self._name("_k")
        self.namespace[name] = value
        return name

    def function(self, node, doc) -> Check:
        name = self._helper(node, doc)
        code = "\n\n".join(self.sources)
        exec(compile(code, "<mrta_msgs_py._fastcheck>", "exec"), self.namespace)  # noqa: S102 - our own code
        return self.namespace[name]

    def _helper(self, node, doc) -> str:
        """Emit ``def _fN(x): ... return True`` for ``node``; returns its name."""
        name = self._name("_f")
        lines: List[str] = []
        self._emit(node, doc, "x", lines, 1)
        self.sources.append("\n".join([f"def {name}(x):"] + lines + ["    return True"]))
        return name

    def _emit(self, node: Any, doc: dict, x: str, out: List[str], depth: int) -> None:
        pad = "    " * depth
        if node is True:
            return
        if node is False:
            out.append(f"{pad}return False")
            return
        if not isinstance(node, dict):
            raise ValueError(f"schema node must be an object or boolean, got {node!r}")
        unknown = set(node) - _SUPPORTED - _ANNOTATIONS
        if unknown:
            raise ValueError(f"fast validator does not support keywords {sorted(unknown)}")

        if "$ref" in node:
            target, target_doc = self.resolve(node["$ref"], doc)
            self._emit(target, target_doc, x, out, depth)
        known = None  # the type of x once the "type" test has passed, if a single one
        if "type" in node:
            names = node["type"] if isinstance(node["type"], list) else [node["type"]]
            test = " or ".join(_TYPE_EXPR[n].format(x=x) for n in names) or "False"
            out.append(f"{pad}if not ({test}):")
            out.append(f"{pad}    return False")
            if len(names) == 1:
                known = names[0]
        for key in ("enum", "const"):
            if key in node:
                allowed = node[key] if key == "enum" else [node[key]]
                if not all(isinstance(a, str) for a in allowed):
                    raise ValueError(f"fast validator supports only string {key}, got {allowed!r}")
                out.append(f"{pad}if not (isinstance({x}, str) and {x} in {self._const(frozenset(allowed))}):")
                out.append(f"{pad}    return False")

        def guarded(type_name: str):
            """Lines under a test that x has ``type_name`` (none needed if already known)."""
            if known == type_name or (type_name == "number" and known == "integer"):
                return pad, depth
            out.append(f"{pad}if {_TYPE_EXPR[type_name].format(x=x)}:")
            out.append(f"{pad}    pass")
            return pad + "    ", depth + 1

        # strings
        if "minLength" in node or "maxLength" in node or "pattern" in node:
            p, _ = guarded("string")
            lo, hi = node.get("minLength"), node.get("maxLength")
            if lo is not None or hi is not None:
                conds = ([f"len({x}) < {int(lo)}"] if lo is not None else []) + \
                        ([f"len({x}) > {int(hi)}"] if hi is not None else [])
                out.append(f"{p}if {' or '.join(conds)}:")
                out.append(f"{p}    return False")
            if "pattern" in node:
                out.append(f"{p}if {self._const(self.compile_pattern(node['pattern']))}.search({x}) is None:")
                out.append(f"{p}    return False")

        # numbers
        if "minimum" in node or "maximum" in node:
            p, _ = guarded("number")
            conds = ([f"{x} < {self._const(node['minimum'])}"] if "minimum" in node else []) + \
                    ([f"{x} > {self._const(node['maximum'])}"] if "maximum" in node else [])
            out.append(f"{p}if {' or '.join(conds)}:")
            out.append(f"{p}    return False")

        # arrays
        if "items" in node or "minItems" in node or "maxItems" in node:
            p, d = guarded("array")
            conds = ([f"len({x}) < {int(node['minItems'])}"] if "minItems" in node else []) + \
                    ([f"len({x}) > {int(node['maxItems'])}"] if "maxItems" in node else [])
            if conds:
                out.append(f"{p}if {' or '.join(conds)}:")
                out.append(f"{p}    return False")
            if "items" in node and node["items"] is not True:
                item = self._name("v")
                if d >= _MAX_INLINE_DEPTH:
                    fn = self._helper(node["items"], doc)
                    out.append(f"{p}for {item} in {x}:")
                    out.append(f"{p}    if not {fn}({item}):")
                    out.append(f"{p}        return False")
                else:
                    body: List[str] = []
                    self._emit(node["items"], doc, item, body, d + 1)
                    if body:
                        out.append(f"{p}for {item} in {x}:")
                        out.extend(body)

        # objects
        props = node.get("properties", {})
        required = tuple(node.get("required", ()))
        additional = node.get("additionalProperties", True)
        if additional not in (True, False):
            raise ValueError("fast validator supports only boolean additionalProperties")
        if props or required or additional is False or "propertyNames" in node or "maxProperties" in node:
            p, d = guarded("object")
            body = []
            if "maxProperties" in node:
                body += [f"{p}if len({x}) > {int(node['maxProperties'])}:", f"{p}    return False"]
            if required:
                body += [f"{p}if not {x}.keys() >= {self._const(frozenset(required))}:", f"{p}    return False"]
            if additional is False:
                body += [f"{p}if not {x}.keys() <= {self._const(frozenset(props))}:", f"{p}    return False"]
            for key, sub in props.items():
                value = self._name("v")
                sub_lines: List[str] = []
                self._emit(sub, doc, value, sub_lines, d + 1)
                if sub_lines and key in required:  # present (checked above)
                    body.append(f"{p}{value} = {x}[{key!r}]")
                    body.extend(line[4:] for line in sub_lines)
                elif sub_lines:
                    body.append(f"{p}{value} = {x}.get({key!r}, _MISSING)")
                    body.append(f"{p}if {value} is not _MISSING:")
                    body.extend(sub_lines)
            if "propertyNames" in node:
                key_var = self._name("v")
                sub_lines = []
                self._emit(node["propertyNames"], doc, key_var, sub_lines, d + 1)
                if sub_lines:
                    body.append(f"{p}for {key_var} in {x}:")
                    body.extend(sub_lines)
            out.extend(body or [f"{p}pass"])

        if "if" in node:
            cond = self._helper(node["if"], doc)
            then_lines: List[str] = []
            else_lines: List[str] = []
            if "then" in node:
                self._emit(node["then"], doc, x, then_lines, depth + 1)
            if "else" in node:
                self._emit(node["else"], doc, x, else_lines, depth + 1)
            out.append(f"{pad}if {cond}({x}):")
            out.extend(then_lines or [f"{pad}    pass"])
            if else_lines:
                out.append(f"{pad}else:")
                out.extend(else_lines)
        # without "if", then/else are ignored (as in the specification)


class _Missing:
    __slots__ = ()


_MISSING = _Missing()
