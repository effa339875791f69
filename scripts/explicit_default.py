"""When a benchmark config's default changes, write the old value into the cached units that
ran with it, so the ledger keeps saying what each unit ran with.

The learning benchmark keys every unit by its effective config's digest
(``benchmarks/learning_minatar.py``'s ``settings``), so a changed default never passes for the
old one. But the ledger lists a unit by its overrides, and a unit that ran on the old default
has none for that key: it would read as a unit of the new default. This rewrites such units'
overrides, only where the digest proves it (the unit's digest equals the digest of its
overrides plus ``KEY=OLD`` on today's config), and drops an override that has become the
default where the digest proves that too. Digests, and so cache keys, never change::

    .venv/bin/python scripts/explicit_default.py ppo.gae_lambda=0.95 \\
        benchmarks/results/learning_minatar.cache.json ~/.cache/byot_ray/learning_minatar/partial.json
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
from byot_ray.files import write_json  # noqa: E402


def _bench():
    """benchmarks/learning_minatar.py, whose digests key the caches."""
    if str(ROOT / "benchmarks") not in sys.path:
        sys.path.insert(0, str(ROOT / "benchmarks"))
    import learning_minatar

    return learning_minatar


def explicit(entries: dict, old: str, config: str = "configs/minatar5.yaml") -> dict[str, list[str]]:
    """Rewrite, in place, the overrides of ``entries`` (a cache's) of ``config``: ``old``
    (``key=value``) added where the unit ran with it as the default, an override equal to
    today's default dropped. Returns {entry key: what was done} for the entries changed."""
    bench = _bench()
    path = bench._config_path(config)
    key = old.split("=", 1)[0]
    done = {}
    for k, e in entries.items():
        st = e["settings"]
        if st.get("config") != config or str(st.get("config_digest", "")).startswith("text-"):
            continue

        def digest(extra):
            return bench._effective_digest(path, st["budget"], st["eval_every"], st["eval_episodes"], extra)

        extra = list(st["extra"])
        if not any(o.split("=", 1)[0] == key for o in extra) and digest([*extra, old]) == st["config_digest"] \
                and digest(extra) != st["config_digest"]:
            st["extra"] = [*extra, old]
            done[k] = [f"added {old}"]
            continue
        noop = [o for o in extra if o.split("=", 1)[0] == key and digest([x for x in extra if x != o]) == st["config_digest"]]
        if noop:
            st["extra"] = [x for x in extra if x not in noop]
            done[k] = [f"dropped {o} (now the default)" for o in noop]
    return done


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="scripts/explicit_default.py", description=__doc__.splitlines()[0])
    p.add_argument("old", metavar="KEY=OLD", help="the key and the default value the older units ran with")
    p.add_argument("caches", nargs="+", help="cache files (the committed snapshot, a work folder's partial.json)")
    p.add_argument("--config", default="configs/minatar5.yaml")
    a = p.parse_args(argv)
    if "=" not in a.old:
        p.error(f"KEY=OLD: {a.old!r} has no '='")
    for cache in a.caches:
        data = json.loads(Path(cache).read_text())
        done = explicit(data["entries"], a.old, a.config)
        write_json(Path(cache), data, indent=1)
        print(f"{cache}: {len(done)} unit(s) rewritten")
        for k, what in done.items():
            print(f"  {k}: {'; '.join(what)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
