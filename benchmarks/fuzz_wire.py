"""A longer fuzz of every wire decoder and key parser than CI runs (tests/test_wire_fuzz.py's
properties with many more examples): ``python benchmarks/fuzz_wire.py [--examples 20000]``.

Prints, as JSON, how many examples each property ran and whether every one gave a value or a
WireError (the only outcomes a receiver must see)."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))


def _bound(inner, kind: str):
    """``inner`` with its message type fixed (hypothesis then draws only the data)."""

    def run(**drawn):
        inner(kind, **drawn)

    return run


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--examples", type=int, default=20000, help="examples per property and message type")
    ns = ap.parse_args(argv)
    from hypothesis import HealthCheck, settings

    import test_wire_fuzz as fz

    cfg = settings(max_examples=ns.examples, deadline=None, database=None,
                   suppress_health_check=list(HealthCheck))
    props = [("random_bytes", fz.test_random_bytes_give_only_wire_errors, True),
             ("mutated", fz.test_mutated_valid_payloads_give_only_wire_errors, True),
             ("hostile_fields", fz.test_valid_maps_with_hostile_fields_give_only_wire_errors, False),
             ("key_index", fz.test_key_index_takes_ascii_digits_only, None),
             ("liveliness_key", fz.test_liveliness_key_parser_takes_ascii_digits_only, None)]
    report, t0 = {"examples_per_property": ns.examples, "runs": {}}, time.monotonic()
    for name, prop, with_radio in props:
        inner = prop.hypothesis.inner_test
        from hypothesis import given

        strategies = prop.hypothesis._given_kwargs
        if with_radio is None:
            cfg(given(**strategies)(inner))()
            report["runs"][name] = ns.examples
            continue
        for kind in sorted(fz.VALID):
            if kind == "radio" and not with_radio:
                continue
            cfg(given(**strategies)(_bound(inner, kind)))()
            report["runs"][f"{name}:{kind}"] = ns.examples
    report["total_examples"] = sum(report["runs"].values())
    report["seconds"] = round(time.monotonic() - t0, 1)
    report["result"] = "only values and WireErrors"
    print(json.dumps(report, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
