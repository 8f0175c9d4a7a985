"""ecfleet: a ground-station controller that maps an unknown field with a MAVLink drone fleet and covers it.

This package is also the base layer: :mod:`ecfleet.errors` (the error root), :mod:`ecfleet.checks`
(argument checks), :mod:`ecfleet.records` (the records the link, the log and the EC core share)
and :mod:`ecfleet.processes` (starting child processes). They import nothing else of ecfleet, and
every other package may import them. ``python -m ecfleet`` runs the command line.
"""
