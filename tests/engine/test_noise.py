"""engine/noise.py draws what numpy's generators draw, to the bit: a run's sensor noise
(default_rng([seed, 0]).standard_normal) and a sweep plan's values and noise seeds
(default_rng(SeedSequence(seed, spawn_key=(i,))): normal, uniform, integers)."""
import numpy as np

from engine import noise


def test_seed_words_are_seed_sequences_state():
    for entropy in ([0, 0], [1, 0], [2**32 - 1, 0], [7, 0, 0, 0, 12], [0, 0, 0, 0, 0]):
        got = noise.seed_words(np.array(entropy, dtype=np.uint64))
        seq = np.random.SeedSequence(entropy[0], spawn_key=tuple(entropy[4:])) \
            if len(entropy) == 5 else np.random.SeedSequence(entropy)
        assert got.tolist() == seq.generate_state(4, np.uint64).tolist()


def test_noise_rows_are_each_seeds_standard_normal():
    seeds = np.arange(2000, dtype=np.int64) * 7919
    seeds[1] = 2**32 - 1
    out = np.empty((len(seeds), 602))
    noise.standard_normal_rows(seeds, out)
    want = np.array([np.random.default_rng([int(s), 0]).standard_normal(602) for s in seeds])
    assert np.array_equal(out.view(np.int64), want.view(np.int64))
    # 1.2 million samples: the ziggurat's wedge and tail branches (about 1 % of draws) are in it
    assert np.sum(np.abs(want) > 3.6541528853610087963519472518) > 100


def test_sweep_draws_are_each_runs_generator():
    normal = np.array([1, 0, 1], dtype=np.int64)
    a, b = np.array([1.0988, 0.5, -3.0]), np.array([0.02, 1.5, 0.0])
    for seed in (0, 1, 2**32 - 1):
        values, seeds = np.empty((1500, 3)), np.empty((1500, 3), dtype=np.int64)
        noise.sweep_draws(seed, 10, normal, a, b, 3, values, seeds)
        for r in range(1500):
            rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(10 + r,)))
            assert values[r].tolist() == [float(rng.normal(1.0988, 0.02)),
                                          float(rng.uniform(0.5, 1.5)),
                                          float(rng.normal(-3.0, 0.0))]
            assert seeds[r].tolist() == [int(rng.integers(0, 2**31 - 1)) for _ in range(3)]


def test_lemire_rejects_as_numpy_does():
    # a range where a quarter of the 32-bit draws are rejected (threshold 2^30 of 2^32)
    rng_excl = 3 * 2**30
    state = noise._seeded(np.array([5, 0, 0, 0, 3], dtype=np.uint64))
    held, got = np.int64(-1), []
    s_hi, s_lo, i_hi, i_lo = map(np.uint64, state)
    for _ in range(400):
        s_hi, s_lo, held, k = noise._lemire(s_hi, s_lo, i_hi, i_lo, np.int64(held),
                                            np.uint64(rng_excl - 1))
        s_hi, s_lo = np.uint64(s_hi), np.uint64(s_lo)
        got.append(int(k))
    g = np.random.default_rng(np.random.SeedSequence(5, spawn_key=(3,)))
    assert got == [int(g.integers(0, rng_excl)) for _ in range(400)]
