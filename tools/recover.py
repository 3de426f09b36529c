"""Recover an unfinished recording: rewrite an MCAP file without a footer into a complete one.

    mason recover recordings/demo-20250101-120000.mcap [-o OUT]
    mason recover recordings/long-20250101-120000/      # a split recording: its unfinished part(s)

A recorder killed with -9 (or a power cut) leaves a file that ends after its last flushed chunk,
or inside a chunk it was writing, with no summary and no footer, which seeking readers (Foxglove,
`mason info`, `mason replay`) refuse. This reads the records in order, as a streaming reader does,
keeps every chunk that is whole (its length present, its CRC right, its compression intact) and
skips a corrupt one, as `mcap recover` does, up to the first record that is truncated or cannot be
framed, and writes them to OUT (default: `<file>.recovered.mcap` next to it) with a fresh summary,
footer, `rosbag2` metadata and a `mason.recovery` metadata record saying what was kept and what was
lost. A complete file with a corrupt chunk is recovered too. It prints how many messages it kept on
which topics and, for each lost chunk, its time range and how many messages on which topics it held
(from the chunk's message index). Given the directory of a split recording, it does this for every
part without a footer (the one being written when the recorder died) that has no recovered copy
yet; the tools then read `<part>.recovered.mcap` in its place.

Exit code 0 when nothing was lost, 1 when something was (a corrupt chunk, an unfinished tail), 2
when a file is not MCAP, holds no complete message or the output cannot be written (one error line
naming it; a half-written output is removed, and the error says where there is room).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from shared.recording.reader import EXIT_BAD_INPUT, BadInput
from shared.recording.recover import Recovered, recover, recover_directory

EXIT_LOST = 1


def report(r: Recovered) -> str:
    if r.complete and r.output is None:
        return (f"{r.source} is complete (it has a footer) with {r.messages['']} messages: nothing to recover "
                f"(--force rewrites it anyway)")
    lines = [f"recovered {r.message_count} messages on {len(r.messages)} topics from {r.source} into {r.output}"]
    width = max((len(t) for t in r.messages), default=5)
    lines += [f"  {t:<{width}}  {n:>9}" for t, n in sorted(r.messages.items())]
    if r.attachments:
        lines.append(f"attachments: {', '.join(r.attachments)}")
    for lost in r.lost:
        held = ", ".join(f"{n} on {r.channel_topics.get(c, f'channel {c}')}"
                         for c, n in sorted(lost.per_channel.items()))
        when = (f"log time {lost.start_ns * 1e-9:.3f}-{lost.end_ns * 1e-9:.3f} s"
                if lost.start_ns is not None and lost.end_ns is not None
                else "time range unreadable")
        lines.append(f"lost a chunk ({when}; {held or 'its message count unknown: no message index'}): {lost.reason}")
    if r.lost:
        lines.append(f"lost {sum(lost.messages for lost in r.lost)} messages in {len(r.lost)} corrupt chunk(s); "
                     f"every other chunk kept")
    if r.problem and r.dropped_bytes:
        lines.append(f"dropped the last {r.dropped_bytes} bytes: {r.problem}")
    elif r.problem:
        lines.append(f"nothing dropped at the end: {r.problem}")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="mason recover", description=__doc__.splitlines()[0])
    p.add_argument("file", help="unfinished MCAP recording, or the directory of a split recording")
    p.add_argument("-o", "--output", metavar="OUT", default=None,
                   help="complete MCAP file to write (default: <file>.recovered.mcap next to it)")
    p.add_argument("--force", action="store_true", help="rewrite even a file that is already complete")
    args = p.parse_args(argv)
    if Path(args.file).is_dir():
        if args.output:
            print(f"recover: error: {args.file} is a directory: its parts are recovered next to themselves; "
                  f"-o takes a single file", file=sys.stderr)
            return EXIT_BAD_INPUT
        try:
            results = recover_directory(args.file, force=args.force)
        except BadInput as exc:
            print(f"recover: error: {exc}", file=sys.stderr)
            return EXIT_BAD_INPUT
        done = [r for r in results if r.output is not None]
        for r in done:
            print(report(r))
        complete = len(results) - len(done)
        print(f"{args.file}: recovered {len(done)} part(s); {complete} part(s) were complete already"
              if done else f"{args.file}: every part is complete (or recovered already): nothing to recover")
        return EXIT_LOST if any(r.lost_anything for r in done) else 0
    try:
        result = recover(args.file, args.output, force=args.force)
    except BadInput as exc:
        print(f"recover: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except OSError as exc:
        print(f"recover: error: cannot write {args.output or 'the output'}: {exc.strerror or exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    print(report(result))
    return EXIT_LOST if result.lost_anything else 0


if __name__ == "__main__":
    sys.exit(main())
