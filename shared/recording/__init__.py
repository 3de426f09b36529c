"""Recordings: the MCAP files the recorder writes and every tool reads, in one place.

`format` is what a recording holds (channel and schema names, message stamps, the recorder's gap,
outage and peer records), `rosbag2` the bag metadata rosbag2 reads, `layout` the record layout
(opcodes, field offsets), `writer` the recorder's chunked writer,
`chunks` the fast chunk reader, `reader` opening files with clear errors and iterating messages,
`split` the files of one run, `summary` what a recording holds, `recover` rewriting an unfinished
file complete, `analysis` a run's tracking and energy figures.
"""
