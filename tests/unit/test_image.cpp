// SPDX-License-Identifier: GPL-3.0-or-later
// Per-slice preprocessing and segmentation (processing/image), checked against direct computations.
#include <gtest/gtest.h>

#include <cmath>
#include <random>

#include "lithoscan/processing/image.hpp"
#include "lithoscan/processing/segment.hpp"

using namespace lithoscan;

namespace {

Frame frame8(std::uint32_t w, std::uint32_t h, const std::vector<std::uint8_t>& values) {
  Frame f = Frame::allocate(w, h, PixelType::u8);
  std::copy(values.begin(), values.end(), f.mutable_pixels8().begin());
  return f;
}

// A slice of disks imaged like the simulator does: pores at level `pore`, matrix at `matrix`, a Gaussian
// blur of `sigma` px, times a gain and a vignetting of 1 - v r^2, with Poisson-like noise.
struct Disk {
  double x, y, r;
};
processing::image::FloatImage disks_slice(std::uint32_t n, const std::vector<Disk>& disks, double pore, double matrix, double gain,
                              double vignetting, double sigma, std::uint64_t seed, bool noise = true) {
  processing::image::FloatImage img(n, n);
  std::mt19937_64 rng(seed);
  for (std::uint32_t y = 0; y < n; ++y) {
    for (std::uint32_t x = 0; x < n; ++x) {
      double occ = 0.0;
      for (const auto& d : disks) {
        const double dist = std::hypot(x - d.x, y - d.y) - d.r;
        occ = std::max(occ, 0.5 * std::erfc(dist / (sigma * std::sqrt(2.0))));
      }
      const double dx = (x + 0.5 - n / 2.0) / (n / 2.0), dy = (y + 0.5 - n / 2.0) / (n / 2.0);
      const double v = 1.0 - vignetting * 0.5 * (dx * dx + dy * dy);
      const double mean = gain * v * (pore * occ + matrix * (1.0 - occ));
      double value = mean;
      if (noise) value = std::poisson_distribution<int>(std::max(mean, 1e-9))(rng);
      img.at(x, y) = static_cast<float>(value);
    }
  }
  return img;
}

// Where the field crosses iso along +x from the disk centre, by linear interpolation.
double crossing_along_x(const processing::image::FloatImage& f, float iso, const Disk& d) {
  const auto y = static_cast<std::uint32_t>(d.y);
  for (auto x = static_cast<std::uint32_t>(d.x); x + 1 < f.width; ++x) {
    const float a = f.at(x, y), b = f.at(x + 1, y);
    if (a > iso && b <= iso) return x + static_cast<double>((a - iso) / (a - b)) - d.x;
  }
  return -1.0;
}

}  // namespace

TEST(Image, HistogramEqualizationFollowsEquationOneExactly) {
  std::mt19937 rng(7);
  std::vector<std::uint8_t> values(40 * 30);
  for (auto& v : values) v = static_cast<std::uint8_t>(std::uniform_int_distribution<int>(20, 90)(rng));
  const Frame in = frame8(40, 30, values);
  const Frame out = processing::image::equalize_histogram(in);
  ASSERT_EQ(out.pixel_type(), PixelType::u8);
  // Direct evaluation of O = sum_{k <= p} hist(k) / (h w) * 256 - 1 for every pixel.
  for (std::size_t i = 0; i < values.size(); ++i) {
    std::size_t at_or_below = 0;
    for (auto v : values) at_or_below += v <= values[i];
    const double o = static_cast<double>(at_or_below) / (40.0 * 30.0) * 256.0 - 1.0;
    EXPECT_EQ(out.pixels8()[i], static_cast<std::uint8_t>(std::clamp(std::lround(o), 0L, 255L))) << i;
  }
  // The brightest grey maps to 255 whatever the input range.
  EXPECT_EQ(*std::max_element(out.pixels8().begin(), out.pixels8().end()), 255);
}

TEST(Image, HistogramEqualizationOfSixteenBitDataGivesEightBit) {
  Frame in = Frame::allocate(4, 1, PixelType::u16);
  const std::uint16_t v[] = {1000, 2000, 3000, 60000};
  std::copy(std::begin(v), std::end(v), in.mutable_pixels16().begin());
  const Frame out = processing::image::equalize_histogram(in);
  ASSERT_EQ(out.pixel_type(), PixelType::u8);
  EXPECT_EQ(out.pixels8()[0], 63);  // 1/4 * 256 - 1
  EXPECT_EQ(out.pixels8()[1], 127);
  EXPECT_EQ(out.pixels8()[2], 191);
  EXPECT_EQ(out.pixels8()[3], 255);
}

TEST(Image, MeanFilterIsTheBoxMeanWithReplicatedBorders) {
  processing::image::FloatImage in(7, 5);
  for (std::size_t i = 0; i < in.size(); ++i) in.pixels[i] = static_cast<float>((i * 37) % 11);
  const auto out = processing::image::mean_filter(in, 3);
  for (int y = 0; y < 5; ++y) {
    for (int x = 0; x < 7; ++x) {
      double sum = 0;
      for (int dy = -1; dy <= 1; ++dy)
        for (int dx = -1; dx <= 1; ++dx) sum += static_cast<double>(in.at(static_cast<std::uint32_t>(std::clamp(x + dx, 0, 6)), static_cast<std::uint32_t>(std::clamp(y + dy, 0, 4))));
      EXPECT_NEAR(static_cast<double>(out.at(static_cast<std::uint32_t>(x), static_cast<std::uint32_t>(y))), sum / 9.0, 1e-4);
    }
  }
}

TEST(Image, TheNoiseMatchedGaussianDividesWhiteNoiseByTheAskedFactor) {
  EXPECT_EQ(processing::image::sigma_for_noise_reduction(1.0), 0.0);
  std::mt19937 rng(7);
  std::normal_distribution<float> noise(0.0f, 1.0f);
  processing::image::FloatImage in(256, 256);
  for (auto& v : in.pixels) v = noise(rng);
  auto stddev = [](const processing::image::FloatImage& im) {  // away from the replicated borders
    double s = 0, s2 = 0, n = 0;
    for (std::uint32_t y = 16; y < im.height - 16; ++y) {
      for (std::uint32_t x = 16; x < im.width - 16; ++x) {
        const double v = im.pixels[std::size_t{y} * im.width + x];
        s += v, s2 += v * v, ++n;
      }
    }
    return std::sqrt(s2 / n - (s / n) * (s / n));
  };
  const double before = stddev(in);
  double last_sigma = 0.0;
  for (double factor : {1.25, 2.0, 3.0, 6.0}) {
    const double sigma = processing::image::sigma_for_noise_reduction(factor);
    EXPECT_GT(sigma, last_sigma) << factor;  // more reduction, a wider kernel
    last_sigma = sigma;
    EXPECT_NEAR(before / stddev(processing::image::gaussian_filter(in, sigma)), factor, 0.05 * factor) << "sigma " << sigma;
  }
  // A flat image stays flat (the kernel sums to one).
  const processing::image::FloatImage flat(64, 64, 3.5f);
  for (float v : processing::image::gaussian_filter(flat, 1.3).pixels) ASSERT_NEAR(v, 3.5f, 1e-5f);
}

TEST(Image, TheZMeanAveragesTheWindowOfEachSliceAsItIsSetAndReplicatesTheEnds) {
  // Slice z holds the value z * z everywhere (not linear, so a wrong window gives a wrong mean).
  constexpr int kSlices = 12;
  auto slice = [](int z) { return processing::image::FloatImage(3, 2, static_cast<float>(z * z)); };
  auto expected = [](int z, int size) {
    double sum = 0;
    for (int k = -size / 2; k <= size / 2; ++k) {
      const int c = std::clamp(z + k, 0, kSlices - 1);
      sum += c * c;
    }
    return sum / size;
  };
  // The window of each emitted slice: 3, widening to 7, then back to 5.
  auto window_of = [](int z) { return z < 4 ? 3 : z < 8 ? 7 : 5; };
  processing::image::ZMean zm(3, 7);
  std::vector<processing::image::FloatImage> out;
  auto take = [&](std::vector<processing::image::FloatImage> ready) {
    for (auto& r : ready) {
      out.push_back(std::move(r));
      zm.set_size(window_of(static_cast<int>(out.size())));  // decided after each slice, as the reconstructor does
    }
  };
  for (int z = 0; z < kSlices; ++z) {
    take(zm.push(slice(z)));
    // The delay is that of the widest window: slice z - 3 is out once slice z is in.
    EXPECT_EQ(static_cast<int>(out.size()), std::max(0, z - 2)) << z;
  }
  for (processing::image::FloatImage f; zm.flush_one(f);) {
    out.push_back(std::move(f));
    zm.set_size(window_of(static_cast<int>(out.size())));
  }
  ASSERT_EQ(static_cast<int>(out.size()), kSlices);
  for (int z = 0; z < kSlices; ++z) {
    for (float v : out[static_cast<std::size_t>(z)].pixels) ASSERT_NEAR(v, expected(z, window_of(z)), 1e-3) << "slice " << z;
  }
  // set_size() is clamped to the widest window; a fixed window has the delay of its own size.
  processing::image::ZMean capped(3, 5);
  capped.set_size(9);
  EXPECT_EQ(capped.size(), 5);
  processing::image::ZMean fixed(3);
  EXPECT_TRUE(fixed.push(slice(0)).empty());
  EXPECT_EQ(fixed.push(slice(1)).size(), 1u);
}

TEST(Image, ClaheKeepsSizeAndTypeAndRaisesLocalContrast) {
  std::vector<std::uint8_t> values(64 * 64);
  for (std::size_t i = 0; i < values.size(); ++i) values[i] = static_cast<std::uint8_t>(100 + (i % 7));  // a faint pattern
  const Frame out = processing::image::clahe(frame8(64, 64, values), {2.0, 4});
  ASSERT_EQ(out.width(), 64u);
  ASSERT_EQ(out.pixel_type(), PixelType::u8);
  const auto [mn, mx] = std::minmax_element(out.pixels8().begin(), out.pixels8().end());
  EXPECT_GT(*mx - *mn, 6);
}

TEST(Image, PreprocessRefusesATruncatedFrame) {
  Frame f = Frame::allocate(16, 16, PixelType::u8);
  f.truncate(100);
  EXPECT_FALSE(processing::image::preprocess(f, {}).has_value());
}

TEST(Image, OtsuSplitsTwoModesBetweenThem) {
  std::vector<float> v;
  std::mt19937 rng(3);
  std::normal_distribution<float> a(40.0f, 5.0f), b(160.0f, 10.0f);
  for (int i = 0; i < 5000; ++i) v.push_back(a(rng));
  for (int i = 0; i < 2000; ++i) v.push_back(b(rng));
  const double t = processing::image::otsu_threshold(v, 0.0f, 255.0f, 256);
  EXPECT_GT(t, 70.0);
  EXPECT_LT(t, 130.0);
}

TEST(Image, AdaptiveSegmentationPutsTheSurfaceHalfWayUnderAttenuationAndVignetting) {
  // Bright and dim slices (gain 1 and 0.15: 150 um of depth at 150 um attenuation is 0.37, this is deeper)
  // with strong vignetting: the 0.5 level of the field must sit on the true radius within a fifth of a pixel.
  const std::vector<Disk> disks{{40, 40, 12}, {150, 60, 9}, {100, 150, 15}, {170, 170, 10}, {30, 170, 8}, {110, 100, 6}};
  for (double gain : {1.0, 0.15}) {
    processing::image::Segmenter seg({});
    processing::image::SegmentedSlice s;
    for (int k = 0; k < 3; ++k) {  // a few slices so the carried pore level settles
      auto raw = disks_slice(200, disks, 120.0, 16.0, gain, 0.4, 1.2, 11 + static_cast<std::uint64_t>(k));
      s = seg.next(processing::image::mean_filter(raw, 3));
    }
    ASSERT_TRUE(s.pores_found);
    for (const auto& d : {disks[0], disks[2], disks[3]}) {
      const double r = crossing_along_x(s.field, s.iso, d);
      EXPECT_NEAR(r, d.r, 0.35) << "gain " << gain << " disk at " << d.x << "," << d.y;
    }
  }
}

TEST(Image, TheCarriedPoreLevelFollowsASlowFallButSteadiesAFastChange) {
  // The signal falls by 1.5 % a slice (attenuation and bleaching). The carry blends in the previous
  // slice's fit; unscaled, that held the level 1.5 % above this slice's (0.5 / (1 - 0.5 / 0.985) = 1.015
  // in steady state), which moved every surface inward at depth. Scaled by the trend (up to 2 % a
  // slice), it does not lag; a sudden drop to half (a slice where the pores are out of focus) is still
  // steadied by the slices before.
  const std::vector<Disk> disks{{40, 40, 12}, {150, 60, 9}, {100, 150, 15}, {170, 170, 10}, {30, 170, 8}, {110, 100, 6}};
  auto level_alone = [&](const processing::image::FloatImage& slice) {
    processing::image::SegmentParams no_carry;
    no_carry.carry = 0.0;
    processing::image::Segmenter fresh(no_carry);
    (void)fresh.next(slice);
    return fresh.summary()["pore_level_per_slice"].back().get<double>();
  };
  auto last_level = [](const processing::image::Segmenter& seg) { return seg.summary()["pore_level_per_slice"].back().get<double>(); };
  processing::image::Segmenter carried({});
  processing::image::FloatImage last;
  for (int k = 0; k < 25; ++k) {
    last = disks_slice(200, disks, 120.0, 16.0, std::pow(0.985, k), 0.4, 1.2, 5, false);
    (void)carried.next(last);
  }
  ASSERT_GT(level_alone(last), 0.0);
  EXPECT_NEAR(last_level(carried) / level_alone(last), 1.0, 0.004);
  // Then one slice at half the level: the carried level stays well above that slice's own.
  const auto dim = disks_slice(200, disks, 120.0, 16.0, 0.5 * std::pow(0.985, 24), 0.4, 1.2, 5, false);
  (void)carried.next(dim);
  EXPECT_GT(last_level(carried) / level_alone(dim), 1.3);
}

TEST(Image, AGlobalThresholdMissesTheSurfaceWhereTheAdaptiveOneDoesNot) {
  // The same disks at the field centre and corner under 40 % vignetting: one threshold for the slice puts
  // the corner disk's edge off by much more than the adaptive field does.
  std::vector<Disk> disks{{22, 22, 12}};
  for (double y : {60.0, 110.0, 160.0})
    for (double x : {60.0, 110.0, 160.0}) disks.push_back({x, y, 10});
  const auto raw = processing::image::mean_filter(disks_slice(200, disks, 120.0, 16.0, 1.0, 0.8, 1.2, 5, false), 3);
  const auto otsu = static_cast<float>(processing::image::otsu_threshold(raw.pixels, 0.0f, 255.0f, 256));
  processing::image::Segmenter seg({});
  const auto s = seg.next(raw);
  const double err_adaptive = std::fabs(crossing_along_x(s.field, s.iso, disks[0]) - 12.0);
  const double err_otsu = std::fabs(crossing_along_x(raw, otsu, disks[0]) - 12.0);
  EXPECT_LT(err_adaptive, 0.3);
  EXPECT_GT(err_otsu, 2.0 * err_adaptive);
}

TEST(Image, ASliceWithoutPoresIsAllMatrix) {
  processing::image::Segmenter seg({});
  const auto raw = disks_slice(128, {}, 120.0, 16.0, 1.0, 0.2, 1.0, 9);
  const auto s = seg.next(processing::image::mean_filter(raw, 3));
  EXPECT_FALSE(s.pores_found);
  EXPECT_EQ(std::count_if(s.field.pixels.begin(), s.field.pixels.end(), [&](float v) { return v > s.iso; }), 0);
}

TEST(Image, DarkPoresAreSegmentedWhenAskedFor) {
  // Invert a bright-pore slice: with pores_bright = false the same surface comes out.
  const std::vector<Disk> disks{{60, 60, 14}, {20, 100, 8}};
  auto raw = disks_slice(128, disks, 200.0, 40.0, 1.0, 0.0, 1.0, 2, false);
  for (auto& v : raw.pixels) v = 255.0f - v;
  processing::image::SegmentParams p;
  p.pores_bright = false;
  processing::image::Segmenter seg(p);
  const auto s = seg.next(raw);
  ASSERT_TRUE(s.pores_found);
  EXPECT_NEAR(crossing_along_x(s.field, s.iso, disks[0]), 14.0, 0.3);
}

TEST(Image, GivenThresholdAndGlobalOtsuUseThePreprocessedIntensity) {
  const auto raw = disks_slice(64, {{32, 32, 10}}, 200.0, 20.0, 1.0, 0.0, 1.0, 1, false);
  processing::image::SegmentParams p;
  p.method = processing::image::SegmentMethod::threshold;
  p.threshold = 110.0;
  processing::image::Segmenter a(p);
  const auto s = a.next(raw);
  EXPECT_FLOAT_EQ(s.iso, 110.0f);
  EXPECT_NEAR(crossing_along_x(s.field, s.iso, {32, 32, 10}), 10.0, 0.3);
  p.method = processing::image::SegmentMethod::global_otsu;
  processing::image::Segmenter b(p);
  (void)b.next(raw);
  EXPECT_GT(b.global_threshold(), 40.0);
  EXPECT_LT(b.global_threshold(), 180.0);
  EXPECT_FALSE(processing::image::parse_segment_method("magic").has_value());
}
