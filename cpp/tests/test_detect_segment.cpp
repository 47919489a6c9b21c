// ScanSegmenter::run (bit masks of returns and of cheap links, 4 rays per AVX2 compare, then a walk
// over the returns) against ScanSegmenter::reference (the ray-by-ray rule) on random scans: runs of
// returns with jumps, holes of every length, NaN / inf / negative / zero ranges, runs through the seam,
// fans of 1 to 300 rays (not multiples of 4 or 64), several max_gap / max_jump / noise settings, on
// both code paths. The runs must be identical (first, last, count, zmin bit for bit, wrapped).
#include <gtest/gtest.h>

#include <cmath>
#include <limits>
#include <random>
#include <vector>

#include "../src/detect_engine.hpp"
#include "../src/simd.hpp"
#include "beaconloc/detect.hpp"

namespace {
using namespace beaconloc;

struct SimdGuard {
  bool before = detail::avx2_enabled();
  ~SimdGuard() { detail::set_avx2_enabled(before); }
};

/// A scan of n rays: objects (runs of ranges with small steps, some with a jump inside), holes, and
/// now and then a non-return of another kind (NaN, +-inf, 0, negative).
std::vector<double> random_scan(std::mt19937& rng, int n) {
  const double nan = std::numeric_limits<double>::quiet_NaN(), inf = std::numeric_limits<double>::infinity();
  std::uniform_real_distribution<double> u(0.0, 1.0);
  std::vector<double> z(static_cast<size_t>(n));
  int i = 0;
  while (i < n) {
    if (u(rng) < 0.4) {  // a hole of 1..5 rays
      const int len = 1 + static_cast<int>(u(rng) * 5);
      for (int k = 0; k < len && i < n; ++k, ++i) {
        const double p = u(rng);
        z[i] = p < 0.6 ? nan : p < 0.7 ? inf : p < 0.8 ? -inf : p < 0.9 ? 0.0 : -0.5;
      }
    } else {  // an object of 1..20 rays at 0.1..6 m, steps of a few mm to a few cm, maybe a jump
      const int len = 1 + static_cast<int>(u(rng) * 20);
      double r = 0.1 + 5.9 * u(rng);
      for (int k = 0; k < len && i < n; ++k, ++i) {
        r += (u(rng) - 0.5) * (u(rng) < 0.1 ? 0.6 : 0.04);
        z[i] = std::max(r, 1e-3);
      }
    }
  }
  return z;
}

void expect_same_runs(const std::vector<detail::ScanRun>& a, const std::vector<detail::ScanRun>& b, int trial) {
  ASSERT_EQ(a.size(), b.size()) << "trial " << trial;
  for (size_t k = 0; k < a.size(); ++k) {
    EXPECT_EQ(a[k].first, b[k].first) << "trial " << trial << " run " << k;
    EXPECT_EQ(a[k].last, b[k].last) << "trial " << trial << " run " << k;
    EXPECT_EQ(a[k].count, b[k].count) << "trial " << trial << " run " << k;
    EXPECT_EQ(a[k].zmin, b[k].zmin) << "trial " << trial << " run " << k;
    EXPECT_EQ(a[k].wrapped, b[k].wrapped) << "trial " << trial << " run " << k;
  }
}

}  // namespace

TEST(DetectSegment, MatchesTheRayByRayRuleOnRandomScans) {
  SimdGuard guard;
  std::mt19937 rng(5);
  std::uniform_int_distribution<int> pick_n(1, 300);
  int trial = 0, wrapped = 0, runs = 0;
  for (int cfg_i = 0; cfg_i < 6; ++cfg_i) {
    DetectorConfig cfg;
    cfg.max_gap = cfg_i % 3;  // 0, 1, 2
    cfg.max_jump = cfg_i < 3 ? 0.05 : 0.01;
    cfg.noise = cfg_i % 2 ? RangeNoise{0.0, 0.0, 0.001524, 1.3103} : RangeNoise{0.005, 0.01, 0.0, 0.0};
    for (int t = 0; t < 60; ++t, ++trial) {
      const int n = t < 8 ? (t == 0 ? 1 : t == 1 ? 4 : t == 2 ? 63 : t == 3 ? 64 : t == 4 ? 65 : t == 5 ? 128 : t == 6 ? 3 : 360)
                          : pick_n(rng);
      const std::vector<double> z = random_scan(rng, n);
      for (bool full : {false, true}) {
        detail::ScanSegmenter seg(cfg, n, full);
        std::vector<detail::ScanRun> ref, fast, portable;
        seg.reference(z.data(), ref);
        detail::set_avx2_enabled(true);
        seg.run(z.data(), fast);
        detail::set_avx2_enabled(false);
        seg.run(z.data(), portable);
        expect_same_runs(ref, fast, trial);
        expect_same_runs(ref, portable, trial);
        for (const auto& r : ref) wrapped += r.wrapped;
        runs += static_cast<int>(ref.size());
        // the return mask: bit i is ray i's return test
        const std::uint64_t* bits = seg.returns();
        for (int i = 0; i < n; ++i)
          EXPECT_EQ((bits[i >> 6] >> (i & 63)) & 1, static_cast<std::uint64_t>(z[i] > 0 && std::isfinite(z[i]))) << i;
      }
    }
  }
  EXPECT_GT(runs, 5000);
  EXPECT_GT(wrapped, 20);  // the seam join was reached
}

TEST(DetectSegment, SeamGapAndAllOrNoReturns) {
  DetectorConfig cfg;  // max_gap 1
  const double nan = std::numeric_limits<double>::quiet_NaN();
  {
    // returns at rays 0-2 and 7-8 of 9, hole 3-6; the seam gap is 0: joined into one wrapped run
    std::vector<double> z{1.0, 1.01, 1.02, nan, nan, nan, nan, 1.0, 0.99};
    detail::ScanSegmenter seg(cfg, 9, true);
    std::vector<detail::ScanRun> runs;
    seg.run(z.data(), runs);
    ASSERT_EQ(runs.size(), 1u);
    EXPECT_TRUE(runs[0].wrapped);
    EXPECT_EQ(runs[0].first, 7);
    EXPECT_EQ(runs[0].last, 2);
    EXPECT_EQ(runs[0].count, 5);
    EXPECT_EQ(runs[0].zmin, 0.99);
    // not a full circle: two runs
    detail::ScanSegmenter open(cfg, 9, false);
    open.run(z.data(), runs);
    ASSERT_EQ(runs.size(), 2u);
    EXPECT_EQ(runs[0].first, 0);
    EXPECT_EQ(runs[0].last, 2);
    EXPECT_EQ(runs[1].first, 7);
    EXPECT_EQ(runs[1].last, 8);
  }
  {
    // one missing ray (gap 1) joins, two do not; a 1 m jump splits
    std::vector<double> z{1.0, nan, 1.0, nan, nan, 1.0, 2.0, 2.0};
    detail::ScanSegmenter seg(cfg, 8, false);
    std::vector<detail::ScanRun> runs;
    seg.run(z.data(), runs);
    ASSERT_EQ(runs.size(), 3u);
    EXPECT_EQ(runs[0].first, 0);
    EXPECT_EQ(runs[0].last, 2);
    EXPECT_EQ(runs[0].count, 2);
    EXPECT_EQ(runs[1].first, 5);
    EXPECT_EQ(runs[1].last, 5);
    EXPECT_EQ(runs[2].first, 6);
    EXPECT_EQ(runs[2].count, 2);
  }
  {
    std::vector<double> none(130, nan), all(130, 1.5);
    detail::ScanSegmenter seg(cfg, 130, true);
    std::vector<detail::ScanRun> runs;
    seg.run(none.data(), runs);
    EXPECT_TRUE(runs.empty());
    seg.run(all.data(), runs);
    ASSERT_EQ(runs.size(), 1u);  // a single run: nothing to join at the seam
    EXPECT_EQ(runs[0].first, 0);
    EXPECT_EQ(runs[0].last, 129);
    EXPECT_EQ(runs[0].count, 130);
    EXPECT_FALSE(runs[0].wrapped);
  }
  {
    detail::ScanSegmenter empty(cfg, 0, true);
    std::vector<detail::ScanRun> runs(3);
    empty.run(nullptr, runs);
    EXPECT_TRUE(runs.empty());
  }
}
