// The identification's precomputed field test and angle wrap (field_test.hpp, exact_pose.hpp) give
// what the plain forms give: FieldTest::inside against inside_polygon on random points (inside, on
// and near the border, in and around the margin band, far away, NaN) for rectangles (axis-aligned and
// rotated), a convex pentagon, an L-shaped and a self-intersecting field, degenerate polygons and
// odd margins; wrap_angle_near against wrap_angle bit for bit.
#include <gtest/gtest.h>

#include <cmath>
#include <cstring>
#include <limits>
#include <random>
#include <vector>

#include "../src/exact_pose.hpp"
#include "../src/field_test.hpp"
#include "beaconloc/identify.hpp"
#include "sim_helpers.hpp"

using namespace beaconloc;

namespace {

bool same_bits(double a, double b) { return std::memcmp(&a, &b, sizeof a) == 0; }

/// Points around the polygon: uniform over its box grown by 3 margins, on the border (vertices and
/// points along edges), at distances from the border just below / at / above the margin (along the
/// edge normals and around the corners), far away and non-finite.
std::vector<Vec2> probe_points(const std::vector<Vec2>& poly, double margin, std::mt19937& rng) {
  std::vector<Vec2> pts;
  const double m = std::isfinite(margin) && margin > 0 ? margin : 0.05;
  double x0 = poly[0].x, x1 = x0, y0 = poly[0].y, y1 = y0;
  for (const Vec2& v : poly) {
    x0 = std::min(x0, v.x); x1 = std::max(x1, v.x); y0 = std::min(y0, v.y); y1 = std::max(y1, v.y);
  }
  std::uniform_real_distribution<double> ux(x0 - 3 * m, x1 + 3 * m), uy(y0 - 3 * m, y1 + 3 * m), u01(0.0, 1.0);
  for (int i = 0; i < 4000; ++i) pts.push_back({ux(rng), uy(rng)});
  const double offsets[] = {0.0, 1e-12, -1e-12, 1e-7, -1e-7, 0.5 * m, m - 1e-9, m, m + 1e-9, m + 2e-6, 2 * m};
  const size_t n = poly.size();
  for (size_t i = 0; i < n; ++i) {
    const Vec2 &a = poly[i], &b = poly[(i + 1) % n];
    const double ex = b.x - a.x, ey = b.y - a.y, len = std::hypot(ex, ey);
    if (!(len > 0)) continue;
    const double nx = ey / len, ny = -ex / len;  // one side's normal (the other: negative offsets)
    for (int k = 0; k < 40; ++k) {
      const double t = k < 2 ? double(k) : u01(rng);
      for (double o : offsets)
        for (double sgn : {1.0, -1.0}) pts.push_back({a.x + t * ex + sgn * o * nx, a.y + t * ey + sgn * o * ny});
    }
    for (int k = 0; k < 16; ++k) {  // around the vertex, at the band's distances
      const double ang = 2 * kPi * k / 16;
      for (double o : offsets) pts.push_back({a.x + o * std::cos(ang), a.y + o * std::sin(ang)});
    }
  }
  const double inf = std::numeric_limits<double>::infinity(), nan = std::numeric_limits<double>::quiet_NaN();
  for (const Vec2& p : {Vec2{1e6, 0.0}, Vec2{-1e300, 1e300}, Vec2{inf, 0.0}, Vec2{0.0, -inf}, Vec2{nan, 0.0},
                        Vec2{0.0, nan}, Vec2{nan, nan}})
    pts.push_back(p);
  return pts;
}

/// FieldTest(poly, margin).inside == inside_polygon(poly, ., margin) on the probe points; returns how
/// many were inside (so that a test can check both outcomes occur).
int check_field(const std::vector<Vec2>& poly, double margin, std::mt19937& rng) {
  const detail::FieldTest F(poly, margin);
  int n_in = 0;
  for (const Vec2& p : probe_points(poly, margin, rng)) {
    const bool want = inside_polygon(poly, p, margin);
    EXPECT_EQ(F.inside(p.x, p.y), want) << "p = (" << p.x << ", " << p.y << "), margin " << margin;
    n_in += want;
  }
  return n_in;
}

std::vector<Vec2> rotated_rect(double cx, double cy, double w, double h, double yaw) {
  std::vector<Vec2> v;
  const double c = std::cos(yaw), s = std::sin(yaw);
  for (const auto& q : {Vec2{w / 2, h / 2}, Vec2{-w / 2, h / 2}, Vec2{-w / 2, -h / 2}, Vec2{w / 2, -h / 2}})
    v.push_back({cx + c * q.x - s * q.y, cy + s * q.x + c * q.y});
  return v;
}

}  // namespace

TEST(IdentPairs, FieldTestEqualsInsidePolygon) {
  std::mt19937 rng(17);
  const std::vector<Vec2> rect = {{-0.85, -0.60}, {0.85, -0.60}, {0.85, 0.60}, {-0.85, 0.60}};
  std::vector<Vec2> rect_cw(rect.rbegin(), rect.rend());  // clockwise, another first vertex
  const std::vector<Vec2> pentagon = {{0.0, -1.3}, {1.3, -0.5}, {1.1, 0.9}, {-0.4, 1.2}, {-1.3, 0.2}};
  const std::vector<Vec2> ell = {{-1.2, -1.0}, {1.2, -1.0}, {1.2, 0.0}, {0.0, 0.0}, {0.0, 1.0}, {-1.2, 1.0}};
  const std::vector<Vec2> star = {{0.0, 1.0}, {0.588, -0.809}, {-0.951, 0.309}, {0.951, 0.309}, {-0.588, -0.809}};
  const std::vector<Vec2> collinear = {{0.0, 0.0}, {1.0, 0.0}, {2.0, 0.0}, {2.0, 1.0}, {0.0, 1.0}};
  const std::vector<Vec2> repeated = {{0.0, 0.0}, {1.0, 0.0}, {1.0, 0.0}, {1.0, 1.0}, {0.0, 1.0}};
  const std::vector<Vec2> far_off = rotated_rect(1e4, -2e4, 3.0, 2.0, 0.0);
  const double nan = std::numeric_limits<double>::quiet_NaN(), inf = std::numeric_limits<double>::infinity();
  for (double margin : {0.05, 0.0, 0.3, 1e-9, -0.05, nan, inf}) {
    EXPECT_GT(check_field(rect, margin, rng), 100);
    check_field(rect_cw, margin, rng);
    check_field(rotated_rect(0.2, -0.1, 1.7, 1.2, 0.4), margin, rng);
    check_field(pentagon, margin, rng);
    check_field(ell, margin, rng);
    check_field(star, margin, rng);
    check_field(collinear, margin, rng);
    check_field(repeated, margin, rng);
    check_field(far_off, margin, rng);
  }
  // which form each field takes (the fast forms are really used where they apply)
  EXPECT_TRUE(detail::FieldTest(rect, 0.05).rect());
  EXPECT_TRUE(detail::FieldTest(rect_cw, 0.05).rect());
  EXPECT_TRUE(detail::FieldTest(rotated_rect(0, 0, 1, 2, 0.4), 0.05).convex());
  EXPECT_FALSE(detail::FieldTest(rotated_rect(0, 0, 1, 2, 0.4), 0.05).rect());
  EXPECT_TRUE(detail::FieldTest(pentagon, 0.05).convex());
  EXPECT_FALSE(detail::FieldTest(ell, 0.05).convex());
  EXPECT_FALSE(detail::FieldTest(star, 0.05).convex());
  EXPECT_FALSE(detail::FieldTest(collinear, 0.05).convex());
  EXPECT_FALSE(detail::FieldTest(rect, nan).convex());
  EXPECT_FALSE(detail::FieldTest(rect, -0.05).convex());
  // no field (fewer than 3 vertices): anywhere
  const detail::FieldTest none(std::vector<Vec2>{}, 0.05);
  EXPECT_FALSE(none.active());
  EXPECT_TRUE(none.inside(1e9, -3.0));
  const std::vector<Vec2> nonfinite = {{0.0, 0.0}, {1.0, 0.0}, {nan, 1.0}};
  check_field(nonfinite, 0.05, rng);
}

TEST(IdentPairs, FieldTestInAndOutOfAMarginBandByHand) {
  // the Robot@Factory field, margin 5 cm: inside, in the band along an edge and round a corner, beyond
  const std::vector<Vec2> rect = {{-0.85, -0.60}, {0.85, -0.60}, {0.85, 0.60}, {-0.85, 0.60}};
  const detail::FieldTest F(rect, 0.05);
  EXPECT_TRUE(F.inside(0.0, 0.0));
  EXPECT_TRUE(F.inside(0.85, 0.0));            // on the edge
  EXPECT_TRUE(F.inside(0.899, 0.0));           // 4.9 cm out
  EXPECT_FALSE(F.inside(0.901, 0.0));          // 5.1 cm out
  EXPECT_TRUE(F.inside(0.88, 0.63));           // 3 cm, 3 cm off the corner: 4.24 cm
  EXPECT_FALSE(F.inside(0.89, 0.64));          // 4 cm, 4 cm: 5.66 cm
  EXPECT_FALSE(F.inside(std::numeric_limits<double>::quiet_NaN(), 0.0));
}

TEST(IdentPairs, WrapAngleNearIsWrapAngleBitForBit) {
  std::mt19937 rng(9);
  std::uniform_real_distribution<double> u(-4 * kPi, 4 * kPi);
  std::vector<double> xs = {0.0, -0.0, kPi, -kPi, 2 * kPi, -2 * kPi, 3 * kPi, -3 * kPi, 4 * kPi, -4 * kPi,
                            std::nextafter(kPi, 10.0), std::nextafter(-kPi, -10.0), std::nextafter(3 * kPi, 0.0),
                            std::nextafter(3 * kPi, 10.0), std::nextafter(-3 * kPi, 0.0), 1e-300, 1e300, -1e300,
                            std::numeric_limits<double>::infinity(), -std::numeric_limits<double>::infinity(),
                            std::numeric_limits<double>::quiet_NaN()};
  for (int i = 0; i < 200000; ++i) xs.push_back(u(rng));
  // half-turned angles, as the layout symmetries give them
  std::uniform_real_distribution<double> w(-kPi, kPi);
  for (int i = 0; i < 50000; ++i) {
    const double a = w(rng);
    xs.push_back(a + kPi);
    xs.push_back(a - kPi);
    xs.push_back(a - w(rng));
  }
  for (double x : xs) EXPECT_TRUE(same_bits(exact::wrap_angle_near(x), wrap_angle(x)) || (std::isnan(x) && std::isnan(wrap_angle(x)) && std::isnan(exact::wrap_angle_near(x)))) << x;
}

// The constellation bound (IdentifyConfig::constellation_index) is exact: on dense random maps of
// 16-120 beacons (uniform in a square of 3 sqrt(N) m, a few metres of view), with range / bearing
// noise, 0-4 clutter observations and a laser offset, every hypothesis the full pair search returns
// (an assignment) is returned with the index too, at the same pose (1e-6: a duplicate of one
// assignment refined from another seed may differ in its last digits), in both configs.
TEST(IdentPairs, ConstellationBoundFindsEveryHypothesisOfTheFullSearch) {
  std::mt19937 rng(14);
  std::uniform_real_distribution<double> u01(0.0, 1.0);
  int compared = 0, hyps = 0;
  for (int trial = 0; trial < 160; ++trial) {
    const int n_b = 16 + static_cast<int>(u01(rng) * 105);
    const double side = 3.0 * std::sqrt(static_cast<double>(n_b));
    std::vector<Beacon> beacons;
    std::vector<Vec2> xy;
    while (static_cast<int>(xy.size()) < n_b) {
      const Vec2 p{side * u01(rng), side * u01(rng)};
      bool ok = true;
      for (const Vec2& q : xy) ok = ok && std::hypot(p.x - q.x, p.y - q.y) > 0.15;
      if (!ok) continue;
      xy.push_back(p);
      beacons.push_back({static_cast<int>(xy.size()), p.x, p.y, 0.04});
    }
    const Pose2 T_bl{0.1 * (trial % 2), 0.0, trial % 3 == 0 ? kPi : 0.0};
    const Pose2 X{side * (0.2 + 0.6 * u01(rng)), side * (0.2 + 0.6 * u01(rng)), kPi * (2 * u01(rng) - 1)};
    const double view = 4.0 + 6.0 * u01(rng);
    std::vector<Vec2> seen;
    for (const Vec2& b : xy)
      if (std::hypot(b.x - X.x, b.y - X.y) < view) seen.push_back(b);
    std::vector<Observation> obs = beaconloc_test::simulate(X, T_bl, seen, 0.005, 0.003, &rng);
    const int n_clutter = trial % 5;
    for (int k = 0; k < n_clutter; ++k) {
      const Vec2 c{X.x + view * (2 * u01(rng) - 1), X.y + view * (2 * u01(rng) - 1)};
      obs.push_back(beaconloc_test::simulate(X, T_bl, {c}, 0.005, 0.003, &rng)[0]);
    }
    if (obs.size() < 2 || obs.size() > 60) continue;
    for (int variant = 0; variant < 2; ++variant) {
      IdentifyConfig on;
      on.report_all = variant == 0;
      on.use_visibility = variant == 1;
      on.range_max = view;
      on.field = {{0, 0}, {side, 0}, {side, side}, {0, side}};
      IdentifyConfig off = on;
      off.constellation_index = false;
      const auto a = identify_global(obs.data(), static_cast<int>(obs.size()), beacons.data(), n_b, T_bl, off);
      const auto b = identify_global(obs.data(), static_cast<int>(obs.size()), beacons.data(), n_b, T_bl, on);
      ++compared;
      hyps += static_cast<int>(a.size());
      for (const Hypothesis& h : a) {
        bool found = false;
        for (const Hypothesis& g : b)
          found = found || (g.beacon_of_obs == h.beacon_of_obs &&
                            std::hypot(g.estimate.pose.x - h.estimate.pose.x, g.estimate.pose.y - h.estimate.pose.y) < 1e-6 &&
                            std::fabs(g.estimate.pose.theta - h.estimate.pose.theta) < 1e-6);
        EXPECT_TRUE(found) << "trial " << trial << " variant " << variant << " n_b " << n_b << " obs " << obs.size();
      }
      if (!on.report_all) {
        EXPECT_EQ(a.size(), b.size()) << "trial " << trial;
      }
    }
  }
  EXPECT_GT(compared, 250);
  EXPECT_GT(hyps, 250);
}

namespace {

/// n_b beacons uniform in a square of side 3 sqrt(n_b) (at least 0.15 m apart), ids 1..n_b.
std::vector<Beacon> random_hall(int n_b, std::mt19937& rng, std::vector<Vec2>* xy) {
  std::uniform_real_distribution<double> u01(0.0, 1.0);
  const double side = 3.0 * std::sqrt(static_cast<double>(n_b));
  std::vector<Beacon> beacons;
  xy->clear();
  while (static_cast<int>(xy->size()) < n_b) {
    const Vec2 p{side * u01(rng), side * u01(rng)};
    bool ok = true;
    for (const Vec2& q : *xy) ok = ok && std::hypot(p.x - q.x, p.y - q.y) > 0.15;
    if (!ok) continue;
    xy->push_back(p);
    beacons.push_back({static_cast<int>(xy->size()), p.x, p.y, 0.04});
  }
  return beacons;
}

bool same_hypotheses(const std::vector<Hypothesis>& a, const std::vector<Hypothesis>& b) {
  if (a.size() != b.size()) return false;
  for (size_t i = 0; i < a.size(); ++i)
    if (a[i].beacon_of_obs != b[i].beacon_of_obs || a[i].estimate.pose.x != b[i].estimate.pose.x ||
        a[i].estimate.pose.y != b[i].estimate.pose.y || a[i].estimate.pose.theta != b[i].estimate.pose.theta)
      return false;
  return true;
}

}  // namespace

// A large map's pair table holds only pairs within 2 (range_max + 1 m): observation pairs farther apart
// (detections beyond the configured range_max) still get every map pair of their window, so the
// hypotheses are bit for bit those with an unlimited range_max (which keeps every pair).
TEST(IdentPairs, PairTableLimitKeepsWindowsBeyondIt) {
  std::mt19937 rng(23);
  std::vector<Vec2> xy;
  const std::vector<Beacon> beacons = random_hall(60, rng, &xy);
  int beyond = 0;
  for (int trial = 0; trial < 12; ++trial) {
    const Pose2 X{xy[trial].x + 0.2, xy[trial].y - 0.1, 0.3 * trial};
    std::vector<Vec2> seen;
    for (const Vec2& b : xy)
      if (std::hypot(b.x - X.x, b.y - X.y) < 9.0 && std::hypot(b.x - X.x, b.y - X.y) > 0.2) seen.push_back(b);
    const std::vector<Observation> obs = beaconloc_test::simulate(X, Pose2{}, seen, 0.005, 0.003, &rng);
    for (const Observation& o : obs) beyond += o.range > 2.0;  // farther than the limited config's range
    for (int all : {0, 1}) {
      IdentifyConfig wide;
      wide.report_all = all != 0;
      IdentifyConfig narrow = wide;
      narrow.range_max = 1.0;  // pair limit 4 m: most observation pairs lie beyond it
      const auto a = identify_global(obs.data(), static_cast<int>(obs.size()), beacons.data(), 60, Pose2{}, wide);
      const auto b = identify_global(obs.data(), static_cast<int>(obs.size()), beacons.data(), 60, Pose2{}, narrow);
      ASSERT_FALSE(a.empty()) << trial;
      EXPECT_TRUE(same_hypotheses(a, b)) << "trial " << trial << " report_all " << all;
      EXPECT_LT(std::hypot(a[0].estimate.pose.x - X.x, a[0].estimate.pose.y - X.y), 0.05) << trial;
    }
  }
  EXPECT_GT(beyond, 50);
}

// A large map's report_all leaves out hypotheses matching fewer than (the most matched - 1)
// observations (chance two-point fits whose presence depended on the search's order), and the
// best hypothesis is the truth; beacons along one line (a degenerate grid: one row of cells) work too.
TEST(IdentPairs, LargeMapReportAllHasNoChanceFits) {
  std::mt19937 rng(31);
  std::vector<Vec2> xy;
  const std::vector<Beacon> beacons = random_hall(150, rng, &xy);
  for (int trial = 0; trial < 8; ++trial) {
    const Pose2 X{xy[trial].x + 0.25, xy[trial].y, -0.4 * trial};
    std::vector<Vec2> seen;
    for (const Vec2& b : xy)
      if (std::hypot(b.x - X.x, b.y - X.y) < 8.0 && std::hypot(b.x - X.x, b.y - X.y) > 0.2) seen.push_back(b);
    std::vector<Observation> obs = beaconloc_test::simulate(X, Pose2{}, seen, 0.005, 0.003, &rng);
    obs.push_back(beaconloc_test::simulate(X, Pose2{}, {{X.x + 1.3, X.y + 0.7}}, 0.005, 0.003, &rng)[0]);  // clutter
    IdentifyConfig cfg;
    cfg.report_all = true;
    cfg.range_max = 8.0;
    const auto h = identify_global(obs.data(), static_cast<int>(obs.size()), beacons.data(), 150, Pose2{}, cfg);
    ASSERT_FALSE(h.empty());
    int most = 0;
    for (const Hypothesis& g : h) most = std::max(most, g.n_matched);
    EXPECT_GE(most, static_cast<int>(seen.size()) - 1) << trial;
    for (const Hypothesis& g : h) EXPECT_GE(g.n_matched, most - 1) << trial;
    EXPECT_LT(std::hypot(h[0].estimate.pose.x - X.x, h[0].estimate.pose.y - X.y), 0.05) << trial;
  }
  // 40 beacons on the x axis at irregular spacing, a sensor beside the line
  std::vector<Beacon> line;
  std::vector<Vec2> lxy;
  double x = 0.0;
  for (int k = 0; k < 40; ++k) {
    x += 0.8 + 0.05 * (k * 7 % 11);
    lxy.push_back({x, 0.0});
    line.push_back({k + 1, x, 0.0, 0.04});
  }
  const Pose2 X{lxy[20].x + 0.3, -1.5, 0.7};
  std::vector<Vec2> seen;
  for (const Vec2& b : lxy)
    if (std::hypot(b.x - X.x, b.y - X.y) < 6.0) seen.push_back(b);
  const std::vector<Observation> obs = beaconloc_test::simulate(X, Pose2{}, seen, 0.005, 0.003, &rng);
  IdentifyConfig cfg;
  cfg.report_all = true;
  const auto h = identify_global(obs.data(), static_cast<int>(obs.size()), line.data(), 40, Pose2{}, cfg);
  ASSERT_FALSE(h.empty());
  // a line of beacons seen from one side: the pose and its mirror image across the line (same beacons)
  bool truth = false;
  for (const Hypothesis& g : h) truth = truth || std::hypot(g.estimate.pose.x - X.x, g.estimate.pose.y - X.y) < 0.05;
  EXPECT_TRUE(truth);
  EXPECT_EQ(h[0].n_matched, static_cast<int>(seen.size()));
}

// Beyond 64 beacons the index searches for three or more matches first (floors of half the
// detections, then 3, then the full search's none, while a hypothesis at the floor could be
// returned) and takes the observation pairs by relative window width, extending a matching first
// (identify.cpp, run_into). Halls of 70-200 beacons seen to 6-14 m (a third to 2.5-4.5 m), with clutter, dropped
// detections, a detection with a poor range (a window of a metre) and a laser offset: every
// hypothesis of three or more matches that the full pair search returns is returned with the index
// too, with the same assignment and pose (1e-6: one assignment refined from another seed differs in
// its last digits), and in the best-set config the same number of hypotheses.
TEST(IdentPairs, ThirdPointRuleAndPairOrderFindEveryHypothesisOfTheFullSearch) {
  std::mt19937 rng(41);
  std::uniform_real_distribution<double> u01(0.0, 1.0);
  int compared = 0, hyps = 0, poor = 0;
  for (int trial = 0; trial < 36; ++trial) {
    std::vector<Vec2> xy;
    const int n_b = 70 + static_cast<int>(u01(rng) * 130);
    const std::vector<Beacon> beacons = random_hall(n_b, rng, &xy);
    const double side = 3.0 * std::sqrt(static_cast<double>(n_b));
    const Pose2 T_bl{0.1 * (trial % 2), 0.0, trial % 3 == 0 ? kPi : 0.0};
    const Pose2 X{side * (0.1 + 0.8 * u01(rng)), side * (0.1 + 0.8 * u01(rng)), kPi * (2 * u01(rng) - 1)};
    const double view = trial % 3 == 2 ? 2.5 + 2.0 * u01(rng) : 6.0 + 8.0 * u01(rng);  // (few in view: the floors fall back)
    std::vector<Vec2> seen;
    for (const Vec2& b : xy) {
      const double r = std::hypot(b.x - X.x, b.y - X.y);
      if (r < view && r > 0.2 && u01(rng) < 0.9) seen.push_back(b);
    }
    std::vector<Observation> obs = beaconloc_test::simulate(X, T_bl, seen, 0.01, 0.002, &rng);
    if (trial % 4 == 1 && !obs.empty()) {  // a detection with a poor range (sigma 25 cm)
      obs[0].range += 0.2 * (2 * u01(rng) - 1);
      obs[0].var_range = 0.0625;
      ++poor;
    }
    for (int k = 0; k < trial % 5; ++k) {
      const Vec2 c{X.x + view * (2 * u01(rng) - 1), X.y + view * (2 * u01(rng) - 1)};
      obs.push_back(beaconloc_test::simulate(X, T_bl, {c}, 0.01, 0.002, &rng)[0]);
    }
    if (obs.size() < 2) continue;
    for (int variant = 0; variant < 2; ++variant) {
      IdentifyConfig on;
      on.report_all = variant == 0;
      on.use_visibility = variant == 1;
      on.range_max = view;
      on.field = {{0, 0}, {side, 0}, {side, side}, {0, side}};
      IdentifyConfig off = on;
      off.constellation_index = false;
      const auto a = identify_global(obs.data(), static_cast<int>(obs.size()), beacons.data(), n_b, T_bl, off);
      const auto b = identify_global(obs.data(), static_cast<int>(obs.size()), beacons.data(), n_b, T_bl, on);
      ++compared;
      for (const Hypothesis& h : a) {
        if (h.n_matched < 3) continue;
        ++hyps;
        bool found = false;
        for (const Hypothesis& g : b)
          found = found || (g.beacon_of_obs == h.beacon_of_obs &&
                            std::hypot(g.estimate.pose.x - h.estimate.pose.x, g.estimate.pose.y - h.estimate.pose.y) < 1e-6 &&
                            std::fabs(g.estimate.pose.theta - h.estimate.pose.theta) < 1e-6);
        EXPECT_TRUE(found) << "trial " << trial << " variant " << variant << " n_b " << n_b << " obs " << obs.size()
                           << " matched " << h.n_matched;
      }
      if (!on.report_all) {
        EXPECT_EQ(a.size(), b.size()) << "trial " << trial;
      }
    }
  }
  EXPECT_GT(compared, 65);
  EXPECT_GT(hyps, 65);
  EXPECT_GE(poor, 9);
}
