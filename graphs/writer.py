"""Writing scenarios back out as TOML that :func:`graphs.scenario.load_scenario` reads.

Python's standard library reads TOML (``tomllib``) but does not write it; this is
the small writer scenario documents need (tables, arrays of tables, inline
arrays and tables, strings, numbers including ``inf``/``nan``, booleans, dates).
A run folder carries ``scenario.toml`` written by :func:`write_scenario`: the
scenario as run, every default and command-line override resolved.

Examples
--------
>>> import tomllib
>>> from graphs.scenario import default_scenario, parse_scenario
>>> sc = default_scenario()
>>> parse_scenario(tomllib.loads(scenario_toml(sc)), source=sc.source) == sc
True
>>> print(dumps({"a": 1, "t": {"x": [1.5, float("inf")], "name": 'say "hi"'}}))
a = 1
<BLANKLINE>
[t]
x = [1.5, inf]
name = "say \\"hi\\""
<BLANKLINE>
"""

import datetime
import math
import os
import re

__all__ = ["dumps", "scenario_toml", "write_scenario"]

_BARE = re.compile(r"^[A-Za-z0-9_-]+$")


def _key(k):
    return k if _BARE.match(k) else _str(k)


def _str(s):
    out = ['"']
    for ch in s:
        o = ord(ch)
        if ch == "\\":
            out.append("\\\\")
        elif ch == '"':
            out.append('\\"')
        elif o < 0x20 or o == 0x7F:
            out.append(f"\\u{o:04X}")
        else:
            out.append(ch)
    out.append('"')
    return "".join(out)


def _value(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return _str(v)
    if isinstance(v, (datetime.datetime, datetime.date, datetime.time)):
        return v.isoformat()
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_key(k)} = {_value(x)}" for k, x in v.items()) + "}"
    if hasattr(v, "item"):  # numpy scalars
        return _value(v.item())
    raise TypeError(f"no TOML for {type(v).__name__}")


def _is_aot(v):
    return isinstance(v, list) and v and all(isinstance(x, dict) for x in v)


def dumps(doc):
    """A TOML document for ``doc`` such that ``tomllib.loads(dumps(doc)) == doc``.

    Top-level dicts become ``[tables]``, lists of dicts ``[[arrays of tables]]``;
    everything deeper is written inline.
    """
    head, body = [], []
    for k, v in doc.items():
        if isinstance(v, dict):
            body.append(f"\n[{_key(k)}]")
            body += [f"{_key(kk)} = {_value(vv)}" for kk, vv in v.items()]
        elif _is_aot(v):
            for t in v:
                body.append(f"\n[[{_key(k)}]]")
                body += [f"{_key(kk)} = {_value(vv)}" for kk, vv in t.items()]
        else:
            head.append(f"{_key(k)} = {_value(v)}")
    return "\n".join(head + body) + "\n"


def scenario_toml(scenario):
    """The scenario as TOML text: :meth:`Scenario.to_document` written by :func:`dumps`."""
    return dumps(scenario.to_document())


def write_scenario(scenario, path):
    """Write ``scenario.toml`` for ``scenario`` at ``path`` (returns the path)."""
    text = scenario_toml(scenario)
    tmp = f"{path}.part"
    with open(tmp, "w", encoding="utf-8") as fh:
        fh.write(text)
    os.replace(tmp, path)
    return path
