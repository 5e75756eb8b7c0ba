"""Generate crazyflock/radio/firmware_toc.json from a crazyflie-firmware source tree.

    python tools/gen_firmware_toc.py /path/to/crazyflie-firmware [--defconfig cf2_defconfig]

Reads the firmware's own declarations -- it copies no code, only the table they declare:
1. the Kconfig defaults (plus `select`s and the chosen defconfig) give the configuration of a
   default build, which for the Crazyflie 2.1 compiles every deck driver whose Kconfig default is y;
2. the Kbuild files (`obj-y` / `obj-$(CONFIG_X)`) give the compiled sources, in link order;
3. in each source (preprocessed for `#if` / `#ifdef` against that configuration) every
   PARAM_GROUP_START / PARAM_ADD* and LOG_GROUP_START / LOG_ADD* gives a group, a name, a type and
   the flags (read-only, persistent, core). A parameter's default is the initial value the source
   spells out for the variable it points at -- `type name = 2.5f;`, or `.field = PID_KP,` in a
   designated struct initializer (a numeric #define of the file or of the headers) -- else 0.

The output is JSON (loaded with json.load, no code): the twin's tables in crazyflock/radio/toc.py
are built from it. Rerun this after a firmware update and commit the regenerated file.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys

PARAM_CTYPES = {"PARAM_UINT8": "uint8_t", "PARAM_INT8": "int8_t", "PARAM_UINT16": "uint16_t",
                "PARAM_INT16": "int16_t", "PARAM_UINT32": "uint32_t", "PARAM_INT32": "int32_t",
                "PARAM_FLOAT": "float"}
LOG_CTYPES = {"LOG_UINT8": "uint8_t", "LOG_INT8": "int8_t", "LOG_UINT16": "uint16_t",
              "LOG_INT16": "int16_t", "LOG_UINT32": "uint32_t", "LOG_INT32": "int32_t",
              "LOG_FLOAT": "float", "LOG_FP16": "FP16"}
PARAM_FLAGS = {"PARAM_RONLY": "ro", "PARAM_PERSISTENT": "persistent", "PARAM_CORE": "core"}

# ----------------------------------------------------------------------------- Kconfig


def read_kconfig(root: str) -> dict[str, str]:
    """Defaults of every `config` symbol in every Kconfig file: {name: 'y' | 'n' | value}."""
    symbols: dict[str, dict] = {}
    choice_default = []
    for dirpath, _, files in os.walk(root):
        for fn in files:
            if fn == "Kconfig":
                _parse_kconfig(os.path.join(dirpath, fn), symbols, choice_default)
    return symbols, choice_default


def _parse_kconfig(path, symbols, choice_default):
    cur = None
    in_choice = False
    with open(path, encoding="utf-8", errors="replace") as fh:
        for raw in fh:
            line = raw.split("#", 1)[0].strip()
            if not line:
                continue
            words = line.split(None, 1)
            kw, rest = words[0], (words[1] if len(words) > 1 else "")
            if kw in ("config", "menuconfig"):
                cur = symbols.setdefault(rest.strip(), {"default": None, "depends": [], "select": [],
                                                        "kind": None, "choice": in_choice})
            elif kw == "choice":
                in_choice, cur = True, None
            elif kw == "endchoice":
                in_choice, cur = False, None
            elif kw in ("bool", "int", "string", "hex", "tristate") and cur is not None:
                cur["kind"] = kw
            elif kw == "default" and cur is None and in_choice:
                choice_default.append(rest.strip().removeprefix("CONFIG_"))
            elif kw == "default" and cur is not None and cur["default"] is None and " if " not in rest:
                cur["default"] = rest.strip().strip('"')
            elif kw == "depends" and cur is not None:
                cur["depends"].append(rest.removeprefix("on").strip())
            elif kw == "select" and cur is not None:
                cur["select"].append(rest.split(" if ")[0].strip())
            elif kw in ("endmenu", "menu", "endif", "if", "source", "comment", "mainmenu"):
                cur = None


def _kexpr(expr: str, cfg: dict) -> bool:
    """A Kconfig dependency: NAME, !NAME, &&, ||, parentheses."""
    py = re.sub(r"[A-Za-z_][A-Za-z0-9_]*", lambda m: str(cfg.get(m.group(0)) == "y"), expr)
    py = py.replace("&&", " and ").replace("||", " or ").replace("!", " not ")
    try:
        return bool(eval(py, {"__builtins__": {}}))  # noqa: S307 (only True/False/and/or/not)
    except SyntaxError:
        return False


def resolve_config(symbols, choice_default, defconfig: dict[str, str]) -> dict[str, str]:
    """Symbol values of a build: defconfig, then defaults whose dependencies hold, then selects."""
    cfg: dict[str, str] = {}
    for name in choice_default:
        cfg[name] = "y"
    for name, val in defconfig.items():
        cfg[name] = val
    for _ in range(4):                    # dependencies refer to each other: iterate to a fixpoint
        for name, s in symbols.items():
            if name in defconfig or s["choice"]:
                continue
            val = s["default"] if s["default"] is not None else ("n" if s["kind"] == "bool" else None)
            if val in symbols:            # `default OTHER_SYMBOL`
                val = cfg.get(val, "n")
            if val is None:
                continue
            if val == "y" and not all(_kexpr(d, cfg) for d in s["depends"]):
                val = "n"
            cfg[name] = val
        for name, s in symbols.items():
            if cfg.get(name) == "y":
                for sel in s["select"]:
                    cfg[sel] = "y"
    return cfg


def read_defconfig(path: str) -> dict[str, str]:
    out = {}
    with open(path, encoding="utf-8") as fh:
        for line in fh:
            m = re.match(r"CONFIG_(\w+)=(.*)", line.strip())
            if m:
                out[m.group(1)] = m.group(2).strip('"')
    return out

# ------------------------------------------------------------------------------ Kbuild


def compiled_sources(root: str, cfg: dict) -> list[str]:
    """Source files of the build, in Kbuild (link) order, starting at src/Kbuild."""
    out: list[str] = []
    _walk_kbuild(os.path.join(root, "src"), cfg, out)
    return out


def _walk_kbuild(d, cfg, out):
    path = os.path.join(d, "Kbuild")
    if not os.path.exists(path):
        return
    with open(path, encoding="utf-8") as fh:
        text = fh.read()
    for m in re.finditer(r"^obj-(y|\$\(CONFIG_(\w+)\))\s*\+=\s*(.+)$", text, re.M):
        if m.group(2) is not None and cfg.get(m.group(2)) != "y":
            continue
        for obj in m.group(3).split():
            if obj.endswith("/"):
                _walk_kbuild(os.path.join(d, obj), cfg, out)
            elif obj.endswith(".o"):
                stem = os.path.join(d, obj[:-2])
                for ext in (".c", ".cpp", ".vtpl"):   # version.o is made from a template
                    if os.path.exists(stem + ext):
                        out.append(stem + ext)
                        break

# ---------------------------------------------------------------------- C declarations


def _strip_comments(text: str) -> str:
    def keep_newlines(m):
        return "\n" * m.group(0).count("\n")
    text = re.sub(r"/\*.*?\*/", keep_newlines, text, flags=re.S)
    return re.sub(r"//[^\n]*", "", text)


def _cexpr(expr: str, cfg: dict, local: dict) -> bool:
    """A preprocessor condition over CONFIG_* and the file's own #defines; unknowns are 0."""
    def defined(m):
        name = m.group(1)
        return "1" if (name in local or cfg.get(name.removeprefix("CONFIG_")) not in (None, "n")) else "0"
    expr = re.sub(r"defined\s*\(?\s*(\w+)\s*\)?", defined, expr)

    def value(m):
        name = m.group(0)
        if name.startswith("CONFIG_"):
            v = cfg.get(name[7:], "0")
            return "1" if v == "y" else ("0" if v == "n" else (v if v.lstrip("-").isdigit() else "0"))
        v = local.get(name, "0")
        return v if re.fullmatch(r"-?\d+", v or "") else ("1" if v == "" else "0")
    expr = re.sub(r"\b[A-Za-z_]\w*\b", value, expr)
    expr = expr.replace("&&", " and ").replace("||", " or ")
    expr = re.sub(r"!(?!=)", " not ", expr)
    try:
        return bool(eval(expr, {"__builtins__": {}}))  # noqa: S307 (digits and operators only)
    except (SyntaxError, TypeError, ZeroDivisionError):
        return False


def active_lines(text: str, cfg: dict, keep_defines: bool = False) -> list[str]:
    """The lines of a C file that a build with `cfg` compiles (#if/#ifdef/#elif/#else/#endif);
    with keep_defines, the live #define lines are kept too."""
    local: dict[str, str] = {}
    stack: list[list[bool]] = []        # [this branch active, some branch already taken]
    out = []
    for line in text.split("\n"):
        s = line.strip()
        m = re.match(r"#\s*(\w+)\s*(.*)", s)
        live = all(f[0] for f in stack)
        if m:
            kw, rest = m.group(1), m.group(2).strip()
            if kw in ("if", "ifdef", "ifndef"):
                if kw == "if":
                    cond = _cexpr(rest, cfg, local)
                else:
                    name = rest.split()[0] if rest else ""
                    cond = _cexpr(f"defined({name})", cfg, local)
                    cond = cond if kw == "ifdef" else not cond
                stack.append([cond, cond])
            elif kw == "elif" and stack:
                cond = not stack[-1][1] and _cexpr(rest, cfg, local)
                stack[-1] = [cond, stack[-1][1] or cond]
            elif kw == "else" and stack:
                stack[-1] = [not stack[-1][1], True]
            elif kw == "endif" and stack:
                stack.pop()
            elif kw == "define" and live:
                parts = rest.split(None, 1)
                if parts and "(" not in parts[0]:
                    local[parts[0]] = parts[1].strip() if len(parts) > 1 else ""
                if keep_defines:
                    out.append(line)
            elif kw == "undef" and live:
                local.pop(rest.strip(), None)
            continue
        if live:
            out.append(line)
    return out


_DECL = re.compile(r"\b(PARAM_GROUP_START|LOG_GROUP_START|PARAM_ADD_CORE_WITH_CALLBACK"
                   r"|PARAM_ADD_WITH_CALLBACK|PARAM_ADD_CORE|PARAM_ADD_FULL|PARAM_ADD|LOG_ADD_CORE|LOG_ADD_BY_FUNCTION|LOG_ADD_DEBUG"
                   r"|LOG_ADD|STATS_CNT_RATE_LOG_ADD_DEBUG|STATS_CNT_RATE_LOG_ADD)\s*\(([^()]*(?:\([^()]*\)[^()]*)*)\)")


_NUM = r"\(?\s*(-?(?:\d+\.\d*|\.\d+|\d+)(?:[eE][-+]?\d+)?)[fFuUlL]*\s*\)?"
_NUM_OR_NAME = r"\(?\s*(-?(?:\d+\.\d*|\.\d+|\d+)(?:[eE][-+]?\d+)?|[A-Z_][A-Z0-9_]*)[fFuUlL]*\s*\)?"


def numeric_macros(text: str) -> dict[str, float]:
    """`#define NAME <number>` of (already preprocessed) lines."""
    out = {}
    for m in re.finditer(r"^\s*#\s*define\s+([A-Za-z_]\w*)\s+" + _NUM + r"\s*$", text, re.M):
        out.setdefault(m.group(1), float(m.group(2)))
    return out


def header_macros(root: str, cfg: dict) -> dict[str, float]:
    """Numeric #defines of the headers a CF2 build sees (other platforms' defaults skipped)."""
    out: dict[str, float] = {}
    for dirpath, _, files in sorted(os.walk(os.path.join(root, "src"))):
        for fn in sorted(files):
            other_platform = fn.startswith("platform_defaults_") and fn != "platform_defaults_cf2.h"
            if not fn.endswith(".h") or other_platform:
                continue
            with open(os.path.join(dirpath, fn), encoding="utf-8", errors="replace") as fh:
                text = _strip_comments(fh.read())
            kept = "\n".join(active_lines(text, cfg, keep_defines=True))
            for k, v in numeric_macros(kept).items():
                out.setdefault(k, v)
    return out


def _value(token: str, macros: dict[str, float]):
    try:
        return float(token)
    except ValueError:
        return macros.get(token)


def _literal_defaults(text: str, macros: dict[str, float]) -> tuple[dict[str, float], dict[str, float]]:
    """Initial values the file spells out, for the defaults of the variables params point at:
    `type name = <number | MACRO>;` (by variable) and `.field = <number | MACRO>,` in designated
    struct initializers (by field name, kept only where every initializer of that field agrees)."""
    plain: dict[str, float] = {}
    for m in re.finditer(r"^(?:static\s+)?(?:const\s+)?(?:volatile\s+)?[A-Za-z_]\w*\s+\**([A-Za-z_]\w*)"
                         r"\s*=\s*" + _NUM_OR_NAME + r"\s*;", text, re.M):
        v = _value(m.group(2), macros)
        if v is not None:
            plain.setdefault(m.group(1), v)
    fields: dict[str, set] = {}
    for m in re.finditer(r"\.([A-Za-z_]\w*)\s*=\s*" + _NUM_OR_NAME + r"\s*[,}]", text):
        v = _value(m.group(2), macros)
        fields.setdefault(m.group(1), set()).add(v)
    return plain, {k: next(iter(v)) for k, v in fields.items() if len(v) == 1 and None not in v}


def _default_of(addr: str, plain: dict, fields: dict) -> float:
    """Default of the variable at `&addr`: a plain variable, or the last field of a struct path."""
    if re.fullmatch(r"\w+", addr):
        return plain.get(addr, 0.0)
    m = re.fullmatch(r"[\w.\->\[\]]*?(?:\.|->)(\w+)", addr)
    return fields.get(m.group(1), 0.0) if m else 0.0


def declarations(path: str, cfg: dict, debug_log: bool, macros: dict | None = None):
    """(params, logs) declared by one compiled file, in order; `macros` are the headers' numeric
    #defines (for defaults spelled as a macro)."""
    with open(path, encoding="utf-8", errors="replace") as fh:
        text = _strip_comments(fh.read())
    code = "\n".join(active_lines(text, cfg, keep_defines=True))
    known = dict(macros or {})
    known.update(numeric_macros(code))
    plain, fields = _literal_defaults(code, known)
    params, logs = [], []
    group = None
    for m in _DECL.finditer(code):
        macro, args = m.group(1), [a.strip() for a in m.group(2).split(",")]
        if macro.endswith("GROUP_START"):
            group = args[0]
            continue
        if macro.startswith("STATS_CNT_RATE_LOG_ADD"):
            if macro.endswith("_DEBUG") and not debug_log:
                continue
            logs.append([group, args[0], "float", []])
            continue
        if macro.startswith("LOG_"):
            if macro == "LOG_ADD_DEBUG" and debug_log:   # log.h: empty when CONFIG_DEBUG_LOG_ENABLE
                continue
            tokens = [t.strip() for t in args[0].split("|")]
            ctype = next(LOG_CTYPES[t] for t in tokens if t in LOG_CTYPES)
            flags = ["core"] if macro == "LOG_ADD_CORE" or "LOG_CORE" in tokens else []
            logs.append([group, args[1], ctype, flags])
            continue
        tokens = [t.strip() for t in args[0].split("|")]
        ctype = next(PARAM_CTYPES[t] for t in tokens if t in PARAM_CTYPES)
        flags = sorted({PARAM_FLAGS[t] for t in tokens if t in PARAM_FLAGS}
                       | ({"core"} if "CORE" in macro else set()))
        addr = args[2].strip().lstrip("&").strip() if len(args) > 2 else ""
        default = _default_of(addr, plain, fields)
        params.append([group, args[1], ctype, flags, default])
    return params, logs


def _dedupe(rows, kind, src_of):
    seen, out = set(), []
    for r in rows:
        key = (r[0], r[1])
        if key in seen:
            print(f"note: duplicate {kind} {r[0]}.{r[1]} in {src_of[id(r)]}: first kept", file=sys.stderr)
            continue
        seen.add(key)
        out.append(r)
    return out


def _git(root: str, *args: str) -> str | None:
    """One line of git's output in the firmware tree, or None (not a git checkout)."""
    try:
        return subprocess.run(["git", "-C", root, *args], capture_output=True, text=True,
                              check=True).stdout.strip() or None
    except (OSError, subprocess.CalledProcessError):
        return None


def generate(root: str, defconfig: str) -> dict:
    symbols, choice_default = read_kconfig(root)
    cfg = resolve_config(symbols, choice_default, read_defconfig(os.path.join(root, "configs", defconfig)))
    debug_log = cfg.get("DEBUG_LOG_ENABLE") == "y"
    params, logs, src_of = [], [], {}
    sources = compiled_sources(root, cfg)
    macros = header_macros(root, cfg)
    for path in sources:
        p, lg = declarations(path, cfg, debug_log, macros)
        for r in p + lg:
            src_of[id(r)] = os.path.relpath(path, root)
        params += p
        logs += lg
    commit = _git(root, "rev-parse", "HEAD")
    describe = _git(root, "describe", "--abbrev=12", "--tags", "HEAD")   # as versionTemplate.py asks
    deck_kbuild = os.path.join(root, "src", "deck", "drivers", "src", "Kbuild")
    deck_opts = set()
    if os.path.exists(deck_kbuild):
        with open(deck_kbuild, encoding="utf-8") as fh:
            deck_opts = set(re.findall(r"obj-\$\(CONFIG_(DECK_\w+)\)", fh.read()))
    decks = sorted(k for k in deck_opts if cfg.get(k) == "y")
    return {"source": "bitcraze/crazyflie-firmware", "commit": commit, "describe": describe,
            "defconfig": defconfig,
            "decks_compiled": decks,
            "param_columns": ["group", "name", "type", "flags", "default"],
            "log_columns": ["group", "name", "type", "flags"],
            "params": _dedupe(params, "param", src_of), "logs": _dedupe(logs, "log", src_of)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("firmware", help="crazyflie-firmware source tree (with src/ and configs/)")
    ap.add_argument("--defconfig", default="cf2_defconfig", help="file in configs/ (default: cf2_defconfig)")
    ap.add_argument("--commit", help="firmware commit to record (default: git rev-parse HEAD in the tree)")
    ap.add_argument("-o", "--out", default=os.path.join(os.path.dirname(__file__), "..", "crazyflock",
                                                        "radio", "firmware_toc.json"))
    a = ap.parse_args(argv)
    if not os.path.isdir(os.path.join(a.firmware, "src")) or not os.path.isfile(
            os.path.join(a.firmware, "configs", a.defconfig)):
        print(f"{a.firmware}: not a crazyflie-firmware tree (needs src/ and configs/{a.defconfig})",
              file=sys.stderr)
        return 2
    table = generate(a.firmware, a.defconfig)
    if a.commit:
        table["commit"] = a.commit
    with open(a.out, "w", encoding="utf-8") as fh:
        fh.write(_dump(table))
    print(f"{a.out}: {len(table['params'])} params, {len(table['logs'])} log variables "
          f"(firmware {table['commit'] or 'unknown commit'}, {a.defconfig})")
    return 0


def _dump(table: dict) -> str:
    """JSON with one TOC entry per line (readable diffs after a firmware update)."""
    head = {k: v for k, v in table.items() if k not in ("params", "logs")}
    parts = [json.dumps(head, indent=1)[:-2]]
    for key in ("params", "logs"):
        rows = ",\n  ".join(json.dumps(r) for r in table[key])
        parts.append(f',\n "{key}": [\n  {rows}\n ]')
    return "".join(parts) + "\n}\n"


if __name__ == "__main__":
    sys.exit(main())
