"""Recordings: the MCAP files the recorder writes and every tool reads, in one place.

`layout` is the record layout (opcodes, field offsets), `writer` the recorder's chunked writer,
`chunks` the fast chunk reader, `reader` opening files with clear errors and iterating messages,
`split` the files of one run, `summary` what a recording holds, `recover` rewriting an unfinished
file complete, `analysis` a run's tracking and energy figures.
"""
