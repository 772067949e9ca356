"""`pyclog validate`: pyclog against stored YADE 2023.02a references.

    pyclog validate [--quick] [--report DIR] [--regenerate] [--device N]   (or python -m pyclog.validate)

Runs pyclog's OpenCL engine (default device, float64; float32 where cheap) on the scenes of the
YADE reference files in data/yade/ and compares, check by check, each with a stated tolerance:

1. contact forces: normal force over four decades of overlap (sphere-sphere, sphere-wall), the
   damping force at imposed approach/separation speeds, the tangential force vs tangential
   displacement at fixed overlap past the Coulomb limit, the lever arms;
2. restitution: head-on sphere-sphere and sphere-wall impacts, e in {0.1, 0.3, 0.5, 0.8, 0.95},
   speeds {0.01, 0.1, 1, 5} m/s, at a fine step (t_H/200) and at the paper's 5e-7 s: measured e,
   contact duration, peak overlap; pyclog's "clamped" force (YADE's) first, then the paper's
   "attractive" one;
3. (full run only) the Chung & Ooi (2011) impact benchmarks: elastic normal impacts (analytic
   Hertz), normal wall impacts at several e, oblique wall impacts (YADE and analytic limits);
4. (full run only) avalanche-size histograms of a small flat hopper, both codes, 500 seeds each;
5. (full run only) the same for a flat hopper whose bed can nearly drain (a tail of P(s)), 300 seeds
   each, and the drained fraction and P(s) of each code from its own fill (YADE's runs from
   makeCloud fills against pyclog's from its own);
6. (full run only) the small hopper again, pyclog on YADE's facet walls
   (--hopper-scenes chooses among 4, 5 and 6).

--quick runs checks 1 and 2 only. The report (report.md and PNG plots) goes to --report
(default ./pyclog-validation/, in the working folder; the clone's committed report is
validation/report/). The exit status is 1 when any check fails. validation/README.md lists every
difference between YADE's Hertz-Mindlin law and docs/model.md that the tolerances cite.

Modules: common (the check record, the context, the stored references), forces (1), restitution (2),
chung_ooi (3), hopper (4-6, over common.HOPPER_SCENES), cloud_fill (a fill made as YADE scripts make one,
for the study of the fill protocol in validation/tail_switches.py), plots, report (report.md and checks.json), yade (--regenerate), cli (the
command). The impacts of checks 2 and 3 are set up and measured by pyclog.core.impact, the harness the
trade-off study and the tests use too.
"""
