"""The model core's per-sample functions, compiled by numba as they stand (docs/model.md, "Kernel form").

No equation is written here. Each kernel is the core's own function object rebuilt with
`types.FunctionType(f.__code__, globals, ...)`, where `globals` is the function's module namespace
with every other kernel it calls replaced by that kernel's compiled dispatcher, and then given to
`numba.njit` (numba resolves a function's globals from `func.__globals__`), inlined into its callers
except the float-only Bouc-Wen increments (CALLED). The kernels are rebuilt in dependency order
(a callee before its callers), found from the names each function's code reads. The one other name
swapped is libm's `expm1`, for engine/elementary.py's (ELEMENTARY: the same function to 2 ulp, at
half the latency).

    jit = compiled()          # one namespace per process; compiling happens at the first call
    H = jit.bw_increment(H, dv, alpha, beta, gamma)
    w = jit.plant_step(bw_s, bw_p, b, a, z, s, p, u)

Under numba a state is a float64 array and a parameter set a tuple of floats (the Python path of
the FMUs uses lists for both); see the core's docstrings for each layout. The module also exports
every kernel by name (`from engine.jit import plant_step`).
"""
import functools
import types

import numba

from fmus.pmp_model import bouc_wen, controllers, creep, linear, plant, prandtl_ishlinskii

from . import elementary, loopgen

# every per-sample function of the core, by module (order does not matter: sorted by calls below)
KERNELS = {
    bouc_wen: ("bw_increment", "bw_increment_n", "bw_step"),
    linear: ("df2t_step", "df2t_rest"),
    prandtl_ishlinskii: ("pi_step",),
    controllers: ("pid_step", "mrac_step", "rdi_step", "controller_step"),
    creep: ("creep_inverse_step",),
    plant: ("plant_step", "plant_measure"),
}

# Kernels compiled as ordinary calls; every other one is inlined into its callers at numba's IR
# level (inline="always"), so that a compiled loop pays no call and no reference counting of its
# array arguments per kernel and sample (measured on a closed loop: 270 -> 190 ns a step). These
# two take floats only (no reference counting), and inlining them at each of their call sites
# multiplies the IR: a closed loop then compiles in 18 s instead of 5 s.
CALLED = ("bw_increment", "bw_increment_n")

# libm functions the kernels call that compiled code takes from engine/elementary.py instead (the
# closed loop's chain holds two expm1 a sample: glibc's costs ~50 cycles of latency, this one ~24)
ELEMENTARY = {"expm1": elementary.expm1}


def originals():
    """{name: the core's Python function} for every kernel."""
    return {name: getattr(module, name) for module, names in KERNELS.items() for name in names}


def dependency_order(functions):
    """Kernel names with every callee before its callers (callees: kernel names the code reads)."""
    calls = {n: [c for c in f.__code__.co_names if c in functions and c != n]
             for n, f in functions.items()}
    order, seen = [], set()

    def visit(name, path):
        if name in seen:
            return
        if name in path:
            raise ValueError(f"engine.jit: kernels call one another in a cycle: {' -> '.join(path + (name,))}")
        for callee in calls[name]:
            visit(callee, path + (name,))
        seen.add(name)
        order.append(name)

    for name in sorted(functions):
        visit(name, ())
    return order


def rebuild(f, replaced):
    """f's code over its module globals with the names in `replaced` swapped for their values."""
    namespace = dict(f.__globals__)
    namespace.update({n: v for n, v in replaced.items() if n in f.__code__.co_names})
    g = types.FunctionType(f.__code__, namespace, f.__name__, f.__defaults__, f.__closure__)
    g.__qualname__, g.__doc__, g.__module__ = f.__qualname__, f.__doc__, f.__module__
    return g


@functools.lru_cache(maxsize=None)
def compiled(elementary=True):
    """A namespace of numba dispatchers, one per kernel, and `names` (the compiled kernels in
    dependency order). The same namespace for every call in a process. elementary=False keeps
    libm's functions: the kernels then equal the core's Python to the bit (tests/engine/test_jit.py)."""
    functions = originals()
    done = {}
    for name in dependency_order(functions):
        inline = "never" if name in CALLED else "always"
        swapped = {**ELEMENTARY, **done} if elementary else done
        done[name] = numba.njit(inline=inline)(rebuild(functions[name], swapped))
    return types.SimpleNamespace(names=tuple(done), **done)


def sources_digest():
    """sha256 of the sources the kernels are compiled from (the core's modules, this file and
    elementary.py; engine.loopgen.KERNEL_SOURCES): a cache of compiled code that calls them is
    stale when it changes."""
    return loopgen.sources_digest()


globals().update({name: getattr(compiled(), name) for name in compiled().names})
