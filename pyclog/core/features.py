"""What a scene needs compiled in: the build-time switches of the OpenCL program.

Only booleans and small integers derived from validated data ever reach the compiler, never scene
text, so no scene value can inject code into the build.
"""

from __future__ import annotations

from dataclasses import dataclass

from pyclog.core import law
from pyclog.core.walls import SHAPES


@dataclass(frozen=True)
class Features:
    precision: str = "float64"  # "float64", "float32", or "mixed" (float64 positions, float32 contacts)
    friction: bool = True  # tangential Mindlin spring, its history, torques and rotation
    damping: bool = True  # viscous normal and tangential damping (off when every e = 1)
    # the added terms of the law compiled in, by switch (pyclog.core.law.added_terms), in registry order;
    # features.<switch> says whether one is
    terms: tuple[str, ...] = ()
    attractive: bool = True  # the total normal force may turn attractive (paper); else clamped at 0
    sliding: str = "elastic_cap"  # Coulomb rule of a sliding contact: "elastic_cap" or "yade" (Scene.sliding)
    spring: str = "total"  # the tangential spring's update (Scene.tangential_spring): "total", "incremental", "rescaled"
    walls: tuple[str, ...] = ()  # the wall shapes compiled in, by kind (pyclog.core.walls.SHAPES), sorted
    # how a neighbour-list build hands out each grain's block of contacts: per work-group (a prefix sum in
    # local memory and one integer atomic a group: GPUs, where a million atomics on one counter would
    # queue) or per grain (one atomic a grain, no barrier: CPUs, where the build's idle launch of every
    # step then costs nothing; measured on PoCL: 7 instead of 34-80 us a step, docs/bench/profile.md).
    # Where a block lands changes no result; the engine picks it by device kind.
    group_pack: bool = True
    # the force passes prefetch, a few grains ahead, what they reach through an index (the sums their
    # partners' pair results, the pair pass its neighbours' motion; clang's __builtin_prefetch: CPUs,
    # PoCL), chosen by the engine where the batch's buffers overflow the device's cache: there it takes
    # a quarter off a step, while a batch that fits loses some per cent (docs/bench/profile.md).
    # It changes no result.
    prefetch: bool = False

    @classmethod
    def of(cls, scene, precision: str | None = None) -> Features:
        return cls(
            precision=precision or scene.precision or "float64",
            friction=law.term("tangential").needed(scene),
            damping=law.term("damping").needed(scene),
            terms=tuple(t.switch for t in law.added_terms() if t.needed(scene)),
            attractive=scene.normal_force == "attractive",
            sliding=scene.sliding,
            spring=scene.tangential_spring,
            walls=tuple(sorted({w.kind for w in scene.walls})),
        )

    def __post_init__(self):
        switches = [t.switch for t in law.added_terms()]
        if set(self.terms) - set(switches):
            from pyclog.errors import ParameterError

            raise ParameterError("features.terms", sorted(set(self.terms) - set(switches)), f"must be added terms of {switches}")
        object.__setattr__(self, "terms", tuple(s for s in switches if s in self.terms))
        for t in law.added_terms(self.terms):
            if t.friction and not self.friction:
                from pyclog.errors import ParameterError

                raise ParameterError(f"features.{t.switch}", True, "needs friction (spins are integrated only with it)")
        if self.spring not in law.term("spring").choices:
            from pyclog.errors import ParameterError

            raise ParameterError("features.spring", self.spring, f"must be one of {law.term('spring').choices}")
        unknown = set(self.walls) - set(SHAPES)
        if unknown:
            from pyclog.errors import ParameterError

            raise ParameterError("features.walls", sorted(unknown), f"must be wall shapes of {sorted(SHAPES)}")
        object.__setattr__(self, "walls", tuple(sorted(set(self.walls))))

    def __getattr__(self, name):
        """features.<switch> of an added term: whether it is compiled in."""
        if name in {t.switch for t in law.added_terms()}:
            return name in self.terms
        raise AttributeError(name)

    @property
    def has_walls(self) -> bool:
        return bool(self.walls)

    def defines(self) -> dict[str, int]:
        """Preprocessor defines, each 0 or 1."""
        d = {
            "PYCLOG_DOUBLE": self.precision == "float64",
            "PYCLOG_MIXED": self.precision == "mixed",
            "PYCLOG_FRICTION": self.friction,
            "PYCLOG_DAMPING": self.damping,
            **{t.define: t.switch in self.terms for t in law.added_terms()},
            "PYCLOG_ATTRACTIVE": self.attractive,
            "PYCLOG_SLIDING_YADE": self.sliding == "yade",
            # the spring keeps its force (incremental, rescaled) rather than its displacement (total)
            "PYCLOG_SPRING_INCREMENTAL": self.spring != "total",
            "PYCLOG_SPRING_RESCALED": self.spring == "rescaled",
            "PYCLOG_WALLS": self.has_walls,
            "PYCLOG_GROUP_PACK": self.group_pack,
            "PYCLOG_PREFETCH": self.prefetch,
            **{f"PYCLOG_WALL_{kind.upper()}": kind in self.walls for kind in SHAPES},
        }
        return {k: int(bool(v)) for k, v in d.items()}

    @classmethod
    def everything(cls, precision: str = "float64", attractive: bool = True, sliding: str = "elastic_cap",
                   spring: str = "total") -> Features:
        """Every optional feature on (attractive, sliding and spring are physics, not options: match the scene's)."""
        return cls(precision=precision, friction=True, damping=True,
                   terms=tuple(t.switch for t in law.added_terms()), attractive=attractive,
                   sliding=sliding, spring=spring, walls=tuple(SHAPES))


def check_build(given: Features, needed: Features):
    """A build may have more features than the scene needs, never fewer, and the same physics."""
    missing = [name for name in ("friction", "damping") if getattr(needed, name) and not getattr(given, name)]
    missing += [name for name in needed.terms if name not in given.terms]
    missing += [f"{kind} walls" for kind in needed.walls if kind not in given.walls]
    if missing:
        from pyclog.errors import ParameterError

        raise ParameterError("features", given, f"the scene needs {', '.join(missing)} compiled in")
    if (given.attractive != needed.attractive or given.precision != needed.precision
            or given.sliding != needed.sliding or given.spring != needed.spring):
        from pyclog.errors import ParameterError

        raise ParameterError("features", given, f"must have attractive = {needed.attractive}, sliding = "
                             f"{needed.sliding!r}, spring = {needed.spring!r} and precision = {needed.precision!r} as the scene does (they "
                             "change the physics, not just the build)")
