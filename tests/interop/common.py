"""Helpers shared by the interop checkers: the mismatch error, assertions, canonical-JSON test, the run loop."""
import json
import sys


class Mismatch(Exception):
    """An artifact read by a standard tool disagrees with what fil says it holds."""


def expect(cond, path, what):
    if not cond:
        raise Mismatch(f"{path}: {what}")


def keys_sorted(text) -> bool:
    """True when every JSON object in `text` lists its keys in sorted order (canonical JSON)."""
    ok = True

    def hook(pairs):
        nonlocal ok
        keys = [k for k, _ in pairs]
        ok = ok and keys == sorted(keys)
        return dict(pairs)

    json.loads(text, object_pairs_hook=hook)
    return ok


def run_checks(jobs):
    """Runs each (label, thunk); prints `ok` lines to stdout and `FAIL` lines to stderr; returns the exit code."""
    ok = True
    for label, thunk in jobs:
        try:
            print(f"ok   {thunk()}")
        except Mismatch as e:
            print(f"FAIL {e}", file=sys.stderr)
            ok = False
        except Exception as e:  # a tool refusing the file is a failure too
            print(f"FAIL {label}: {type(e).__name__}: {e}", file=sys.stderr)
            ok = False
    return 0 if ok else 1
