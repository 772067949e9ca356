"""A tiny soft hopper scene shared by the hopper and CLI tests: 150 grains of 7 MPa in 6 d."""

from pyclog.hopper import config

TINY = """
[grains]
diameter = "1 mm"
count = 150
[material]
young = 7e6
[hopper]
diameter = "6 d"
outlet = "{outlet}"
angle = {angle}
[protocol]
fill_fraction = 0.3
fill_gap = "1 d"
min_fill_time = 0.08
max_fill_time = 0.4
clog_time = 0.05
max_discharge_time = {discharge}
open_plate = {open_plate}
[numerics]
dt_rayleigh = 0.3
poll_steps = 100
"""


def tiny(outlet="3 d", angle=0.0, discharge=0.6, open_plate="true", **changes):
    cfg = config.load(TINY.format(outlet=outlet, angle=angle, discharge=discharge, open_plate=open_plate), is_text=True)
    return cfg.with_changes(changes) if changes else cfg
