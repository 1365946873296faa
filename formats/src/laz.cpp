// SPDX-License-Identifier: GPL-3.0-or-later
// LAZ decoding (formats/laz.hpp), written for Lithoscan from the published description of LASzip
// (Isenburg, "LASzip: lossless compression of LiDAR data", and the LAZ format notes): an adaptive
// binary arithmetic coder (after Said's "FastAC"), integer residuals coded as a bit count k and the k
// low bits, and per-item predictors. Implemented: the point-wise chunked compressor (LASzip VLR
// compressor 1 and 2) with the version 2 items POINT10, GPSTIME11, RGB12 and BYTE (point formats 0-3
// with extra bytes), and the layered chunked compressor (3) with the version 3 items POINT14, RGB14,
// RGBNIR14 and BYTE14 (formats 6-8 with extra bytes). Wave packets (formats 4, 5, 9, 10) are refused.
#include "lithoscan/formats/laz.hpp"

#include <algorithm>
#include <array>
#include <cstring>
#include <limits>
#include <optional>

#include <fmt/format.h>

#include "lithoscan/formats/las.hpp"
#include "bytes.hpp"

namespace lithoscan::formats {
namespace {

using bytes::get;

// ---------------------------------------------------------------------------------------------------
// Adaptive models

constexpr std::uint32_t kBitLengthShift = 13, kBitMaxCount = 1U << 13;
constexpr std::uint32_t kSymLengthShift = 15, kSymMaxCount = 1U << 15;
constexpr std::uint32_t kMinLength = 0x01000000U, kMaxLength = 0xFFFFFFFFU;

struct BitModel {
  std::uint32_t bit_0_count = 1, bit_count = 2, bit_0_prob = 1U << (kBitLengthShift - 1), update_cycle = 4, until_update = 4;
  void update() {
    if ((bit_count += update_cycle) > kBitMaxCount) {
      bit_count = (bit_count + 1) >> 1;
      bit_0_count = (bit_0_count + 1) >> 1;
      if (bit_0_count == bit_count) ++bit_count;
    }
    const std::uint32_t scale = 0x80000000U / bit_count;
    bit_0_prob = (bit_0_count * scale) >> (31 - kBitLengthShift);
    update_cycle = std::min<std::uint32_t>((5 * update_cycle) >> 2, 64);
    until_update = update_cycle;
  }
};

struct SymbolModel {
  std::uint32_t symbols = 0, last_symbol = 0, table_size = 0, table_shift = 0;
  std::uint32_t total_count = 0, update_cycle = 0, until_update = 0;
  std::vector<std::uint32_t> distribution, count, table;

  explicit SymbolModel(std::uint32_t n = 2) { init(n); }
  void init(std::uint32_t n) {
    symbols = n;
    last_symbol = n - 1;
    if (n > 16) {
      std::uint32_t bits = 3;
      while (n > (1U << (bits + 2))) ++bits;
      table_size = 1U << bits;
      table_shift = kSymLengthShift - bits;
      table.assign(table_size + 2, 0);
    } else {
      table_size = table_shift = 0;
      table.clear();
    }
    distribution.assign(n, 0);
    count.assign(n, 1);
    total_count = 0;
    update_cycle = n;
    update();
    until_update = update_cycle = (n + 6) >> 1;
  }
  void update() {
    if ((total_count += update_cycle) > kSymMaxCount) {
      total_count = 0;
      for (std::uint32_t k = 0; k < symbols; ++k) total_count += (count[k] = (count[k] + 1) >> 1);
    }
    std::uint32_t sum = 0, s = 0;
    const std::uint32_t scale = 0x80000000U / total_count;
    if (table_size == 0) {
      for (std::uint32_t k = 0; k < symbols; ++k) {
        distribution[k] = (scale * sum) >> (31 - kSymLengthShift);
        sum += count[k];
      }
    } else {
      for (std::uint32_t k = 0; k < symbols; ++k) {
        distribution[k] = (scale * sum) >> (31 - kSymLengthShift);
        sum += count[k];
        const std::uint32_t w = distribution[k] >> table_shift;
        while (s < w) table[++s] = k - 1;
      }
      table[0] = 0;
      while (s <= table_size) table[++s] = symbols - 1;
    }
    update_cycle = std::min((5 * update_cycle) >> 2, (symbols + 6) << 3);
    until_update = update_cycle;
  }
};

// ---------------------------------------------------------------------------------------------------
// The arithmetic decoder over one chunk's bytes. Reading past the end yields zeros and is counted, so
// that a chunk cut short is noticed without reading outside the buffer.

class Decoder {
 public:
  void start(const std::uint8_t* begin, const std::uint8_t* end) {
    p_ = begin;
    end_ = end;
    overrun_ = 0;
    value_ = (std::uint32_t{byte()} << 24) | (std::uint32_t{byte()} << 16) | (std::uint32_t{byte()} << 8) | byte();
    length_ = kMaxLength;
  }
  [[nodiscard]] std::size_t overrun() const noexcept { return overrun_; }
  [[nodiscard]] const std::uint8_t* position() const noexcept { return p_; }

  std::uint32_t bit(BitModel& m) {
    const std::uint32_t x = m.bit_0_prob * (length_ >> kBitLengthShift);
    std::uint32_t sym;
    if (value_ < x) {
      sym = 0;
      length_ = x;
      ++m.bit_0_count;
    } else {
      sym = 1;
      value_ -= x;
      length_ -= x;
    }
    if (length_ < kMinLength) renormalize();
    if (--m.until_update == 0) m.update();
    return sym;
  }

  std::uint32_t symbol(SymbolModel& m) {
    std::uint32_t n, sym, x, y = length_;
    if (!m.table.empty()) {
      length_ >>= kSymLengthShift;
      const std::uint32_t dv = value_ / length_;
      const std::uint32_t t = dv >> m.table_shift;
      sym = m.table[t];
      n = m.table[t + 1] + 1;
      while (n > sym + 1) {
        const std::uint32_t k = (sym + n) >> 1;
        if (m.distribution[k] > dv) n = k;
        else sym = k;
      }
      x = m.distribution[sym] * length_;
      if (sym != m.last_symbol) y = m.distribution[sym + 1] * length_;
    } else {
      x = sym = 0;
      length_ >>= kSymLengthShift;
      n = m.symbols;
      std::uint32_t k = n >> 1;
      do {
        const std::uint32_t z = length_ * m.distribution[k];
        if (z > value_) {
          n = k;
          y = z;
        } else {
          sym = k;
          x = z;
        }
      } while ((k = (sym + n) >> 1) != sym);
    }
    value_ -= x;
    length_ = y - x;
    if (length_ < kMinLength) renormalize();
    ++m.count[sym];
    if (--m.until_update == 0) m.update();
    return sym;
  }

  std::uint32_t bits(std::uint32_t n) {
    if (n > 19) {
      const std::uint32_t lower = raw(16);
      return (bits(n - 16) << 16) | lower;
    }
    return raw(n);
  }
  std::uint32_t int32() {
    const std::uint32_t lower = raw(16);
    return (raw(16) << 16) | lower;
  }

 private:
  std::uint32_t raw(std::uint32_t n) {
    length_ >>= n;
    const std::uint32_t sym = value_ / length_;
    value_ -= length_ * sym;
    if (length_ < kMinLength) renormalize();
    return sym;
  }
  std::uint8_t byte() {
    if (p_ < end_) return *p_++;
    ++overrun_;
    return 0;
  }
  void renormalize() {
    do {
      value_ = (value_ << 8) | byte();
    } while ((length_ <<= 8) < kMinLength);
  }
  const std::uint8_t* p_ = nullptr;
  const std::uint8_t* end_ = nullptr;
  std::size_t overrun_ = 0;
  std::uint32_t value_ = 0, length_ = kMaxLength;
};

// Integers as a prediction plus a corrector: the corrector's bit count k (a symbol), then its value
// within [-(2^k - 1), -2^(k-1)] u [2^(k-1), 2^k] (k <= 8: one symbol; larger k: the top 8 bits as a
// symbol and the rest raw).
class IntegerDecoder {
 public:
  IntegerDecoder(std::uint32_t bits, std::uint32_t contexts, std::uint32_t bits_high = 8) : bits_high_(bits_high), contexts_(contexts) {
    if (bits > 0 && bits < 32) {
      corr_bits_ = bits;
      corr_range_ = 1U << bits;
      corr_min_ = -static_cast<std::int32_t>(corr_range_ / 2);
    } else {
      corr_bits_ = 32;
      corr_range_ = 0;
      corr_min_ = std::numeric_limits<std::int32_t>::min();
    }
    reset();
  }
  void reset() {
    k_models_.assign(contexts_, SymbolModel(corr_bits_ + 1));
    corrector0_ = BitModel{};
    correctors_.clear();
    correctors_.emplace_back(2);  // unused slot 0
    for (std::uint32_t i = 1; i <= corr_bits_; ++i) correctors_.emplace_back(i <= bits_high_ ? 1U << i : 1U << bits_high_);
    k_ = 0;
  }
  std::int32_t decode(Decoder& d, std::int32_t pred, std::uint32_t context) {
    const std::int32_t corr = corrector(d, k_models_[context]);
    auto real = static_cast<std::int32_t>(static_cast<std::uint32_t>(pred) + static_cast<std::uint32_t>(corr));
    if (real < 0) real = static_cast<std::int32_t>(static_cast<std::uint32_t>(real) + corr_range_);
    else if (static_cast<std::uint32_t>(real) >= corr_range_ && corr_range_ != 0) real = static_cast<std::int32_t>(static_cast<std::uint32_t>(real) - corr_range_);
    return real;
  }
  [[nodiscard]] std::uint32_t k() const noexcept { return k_; }

 private:
  std::int32_t corrector(Decoder& d, SymbolModel& km) {
    k_ = d.symbol(km);
    if (k_ == 0) return static_cast<std::int32_t>(d.bit(corrector0_));
    if (k_ >= 32) return corr_min_;
    std::int32_t c;
    if (k_ <= bits_high_) {
      c = static_cast<std::int32_t>(d.symbol(correctors_[k_]));
    } else {
      const std::uint32_t k1 = k_ - bits_high_;
      const std::uint32_t hi = d.symbol(correctors_[k_]);
      const std::uint32_t lo = d.bits(k1);
      c = static_cast<std::int32_t>((hi << k1) | lo);
    }
    if (c >= static_cast<std::int32_t>(1U << (k_ - 1))) return c + 1;
    return static_cast<std::int32_t>(static_cast<std::uint32_t>(c) - ((1U << k_) - 1));
  }
  std::uint32_t bits_high_, contexts_, corr_bits_ = 32, corr_range_ = 0;
  std::int32_t corr_min_ = 0;
  std::vector<SymbolModel> k_models_;
  BitModel corrector0_;
  std::vector<SymbolModel> correctors_;
  std::uint32_t k_ = 0;
};

std::uint8_t fold(int v) { return static_cast<std::uint8_t>(v < 0 ? v + 256 : (v > 255 ? v - 256 : v)); }
int clamp8(int v) { return v < 0 ? 0 : (v > 255 ? 255 : v); }

// Median of the last five values, kept incrementally (the x and y difference predictors).
struct Median5 {
  std::array<std::int32_t, 5> v{};
  bool high = true;
  [[nodiscard]] std::int32_t get() const noexcept { return v[2]; }
  void add(std::int32_t x) {
    if (high) {
      if (x < v[2]) {
        v[4] = v[3];
        v[3] = v[2];
        if (x < v[0]) v[2] = v[1], v[1] = v[0], v[0] = x;
        else if (x < v[1]) v[2] = v[1], v[1] = x;
        else v[2] = x;
      } else {
        if (x < v[3]) v[4] = v[3], v[3] = x;
        else v[4] = x;
        high = false;
      }
    } else {
      if (v[2] < x) {
        v[0] = v[1];
        v[1] = v[2];
        if (v[4] < x) v[2] = v[3], v[3] = v[4], v[4] = x;
        else if (v[3] < x) v[2] = v[3], v[3] = x;
        else v[2] = x;
      } else {
        if (v[1] < x) v[0] = v[1], v[1] = x;
        else v[0] = x;
        high = true;
      }
    }
  }
};

// Context of a point by its return number r and number of returns n ([n][r]).
constexpr std::uint8_t kReturnMap[8][8] = {{15, 14, 13, 12, 11, 10, 9, 8}, {14, 0, 1, 3, 6, 10, 10, 9}, {13, 1, 2, 4, 7, 11, 11, 10},
                                           {12, 3, 4, 5, 8, 12, 12, 11},    {11, 6, 7, 8, 9, 13, 13, 12}, {10, 10, 11, 12, 13, 14, 14, 13},
                                           {9, 10, 11, 12, 13, 14, 15, 14}, {8, 9, 10, 11, 12, 13, 14, 15}};
constexpr std::uint8_t return_level(int n, int r) { return static_cast<std::uint8_t>(n > r ? n - r : r - n); }

// ---------------------------------------------------------------------------------------------------
// Items (version 2)

struct ItemDecoder {
  virtual ~ItemDecoder() = default;
  virtual void init(const std::uint8_t* first) = 0;  // the chunk's first point, stored raw
  virtual void decode(Decoder& d, std::uint8_t* out) = 0;
};

struct Point10 final : ItemDecoder {
  std::array<std::uint8_t, 20> last{};
  std::array<std::uint16_t, 16> last_intensity{};
  std::array<Median5, 16> dx_median, dy_median;
  std::array<std::int32_t, 8> last_height{};
  SymbolModel changed{64};
  IntegerDecoder ic_intensity{16, 4}, ic_source{16, 1}, ic_dx{32, 2}, ic_dy{32, 22}, ic_z{32, 20};
  std::array<SymbolModel, 2> scan_angle{SymbolModel(256), SymbolModel(256)};
  std::array<std::optional<SymbolModel>, 256> bit_byte, classification, user_data;

  void init(const std::uint8_t* first) override {
    std::memcpy(last.data(), first, 20);
    last_intensity.fill(0);
    dx_median.fill(Median5{});
    dy_median.fill(Median5{});
    last_height.fill(0);
    changed.init(64);
    ic_intensity.reset(), ic_source.reset(), ic_dx.reset(), ic_dy.reset(), ic_z.reset();
    scan_angle[0].init(256), scan_angle[1].init(256);
    for (auto* a : {&bit_byte, &classification, &user_data}) {
      for (auto& m : *a) m.reset();
    }
  }
  static SymbolModel& lazy(std::optional<SymbolModel>& m) {
    if (!m) m.emplace(256);
    return *m;
  }
  void decode(Decoder& d, std::uint8_t* out) override {
    const std::uint32_t cv = d.symbol(changed);
    if (cv & 32) last[14] = static_cast<std::uint8_t>(d.symbol(lazy(bit_byte[last[14]])));
    const int r = last[14] & 7, n = (last[14] >> 3) & 7;
    const int m = kReturnMap[n][r], l = return_level(n, r);
    std::uint16_t intensity = last_intensity[static_cast<std::size_t>(m)];
    if (cv) {
      if (cv & 16) {
        intensity = static_cast<std::uint16_t>(ic_intensity.decode(d, last_intensity[static_cast<std::size_t>(m)], m < 3 ? static_cast<std::uint32_t>(m) : 3U));
        last_intensity[static_cast<std::size_t>(m)] = intensity;
      }
      if (cv & 8) last[15] = static_cast<std::uint8_t>(d.symbol(lazy(classification[last[15]])));
      if (cv & 4) {
        const std::uint32_t v = d.symbol(scan_angle[(last[14] >> 6) & 1]);
        last[16] = fold(static_cast<int>(v) + last[16]);
      }
      if (cv & 2) last[17] = static_cast<std::uint8_t>(d.symbol(lazy(user_data[last[17]])));
      if (cv & 1) {
        const auto src = static_cast<std::uint16_t>(ic_source.decode(d, get<std::uint16_t>(last.data() + 18), 0));
        std::memcpy(last.data() + 18, &src, 2);
      }
    }
    const auto um = static_cast<std::size_t>(m);
    // x: the median of the last five x differences of points with the same return context.
    const std::int32_t dx = ic_dx.decode(d, dx_median[um].get(), n == 1 ? 1 : 0);
    const std::int32_t x = static_cast<std::int32_t>(static_cast<std::uint32_t>(get<std::int32_t>(last.data())) + static_cast<std::uint32_t>(dx));
    dx_median[um].add(dx);
    std::uint32_t kb = ic_dx.k();
    const std::int32_t dy = ic_dy.decode(d, dy_median[um].get(), (n == 1 ? 1U : 0U) + (kb < 20 ? (kb & ~1U) : 20U));
    const std::int32_t y = static_cast<std::int32_t>(static_cast<std::uint32_t>(get<std::int32_t>(last.data() + 4)) + static_cast<std::uint32_t>(dy));
    dy_median[um].add(dy);
    kb = (ic_dx.k() + ic_dy.k()) / 2;
    const std::int32_t z = ic_z.decode(d, last_height[static_cast<std::size_t>(l)], (n == 1 ? 1U : 0U) + (kb < 18 ? (kb & ~1U) : 18U));
    last_height[static_cast<std::size_t>(l)] = z;
    std::memcpy(last.data(), &x, 4);
    std::memcpy(last.data() + 4, &y, 4);
    std::memcpy(last.data() + 8, &z, 4);
    std::memcpy(last.data() + 12, &intensity, 2);
    std::memcpy(out, last.data(), 20);
  }
};

struct GpsTime11 final : ItemDecoder {
  static constexpr std::int32_t kMulti = 500, kMultiMinus = -10;
  static constexpr std::uint32_t kUnchanged = kMulti - kMultiMinus + 1, kCodeFull = kMulti - kMultiMinus + 2, kTotal = kMulti - kMultiMinus + 6;
  std::array<std::int64_t, 4> last_time{};
  std::array<std::int32_t, 4> last_diff{};
  std::array<std::int32_t, 4> extreme{};
  std::uint32_t last = 0, next = 0;
  SymbolModel multi{kTotal}, zero_diff{6};
  IntegerDecoder ic{32, 9};

  void init(const std::uint8_t* first) override {
    last = next = 0;
    last_diff.fill(0);
    extreme.fill(0);
    last_time.fill(0);
    last_time[0] = get<std::int64_t>(first);
    multi.init(kTotal);
    zero_diff.init(6);
    ic.reset();
  }
  // The time is the bit pattern of a double, stepped as a 64-bit integer; a corrupt or hostile stream
  // can step it past INT64_MAX, which LASzip's own arithmetic wraps (two's complement) and which
  // signed addition in C++ leaves undefined: the step is made unsigned, the same bits on valid data.
  static void wrap_add(std::int64_t& t, std::int64_t step) {
    t = static_cast<std::int64_t>(static_cast<std::uint64_t>(t) + static_cast<std::uint64_t>(step));
  }
  void full(Decoder& d) {
    next = (next + 1) & 3;
    const auto hi = static_cast<std::uint32_t>(ic.decode(d, static_cast<std::int32_t>(static_cast<std::uint64_t>(last_time[last]) >> 32), 8));
    const std::uint64_t v = (static_cast<std::uint64_t>(hi) << 32) | d.int32();
    last_time[next] = static_cast<std::int64_t>(v);
    last = next;
    last_diff[last] = 0;
    extreme[last] = 0;
  }
  void decode(Decoder& d, std::uint8_t* out) override {
    for (int guard = 0; guard < 8; ++guard) {
      if (last_diff[last] == 0) {
        const std::uint32_t m = d.symbol(zero_diff);
        if (m == 1) {
          last_diff[last] = ic.decode(d, 0, 0);
          wrap_add(last_time[last], last_diff[last]);
          extreme[last] = 0;
        } else if (m == 2) {
          full(d);
        } else if (m > 2) {
          last = (last + m - 2) & 3;
          continue;  // the same point, from another sequence
        }
      } else {
        std::uint32_t m = d.symbol(multi);
        if (m == 1) {
          wrap_add(last_time[last], ic.decode(d, last_diff[last], 1));
          extreme[last] = 0;
        } else if (m < kUnchanged) {
          std::int32_t diff;
          auto mul = [](std::int32_t a, std::int32_t b) { return static_cast<std::int32_t>(static_cast<std::uint32_t>(a) * static_cast<std::uint32_t>(b)); };
          auto extreme_step = [&](std::int32_t v) {
            if (++extreme[last] > 3) {
              last_diff[last] = v;
              extreme[last] = 0;
            }
          };
          if (m == 0) {
            diff = ic.decode(d, 0, 7);
            extreme_step(diff);
          } else if (m < static_cast<std::uint32_t>(kMulti)) {
            diff = ic.decode(d, mul(static_cast<std::int32_t>(m), last_diff[last]), m < 10 ? 2 : 3);
          } else if (m == static_cast<std::uint32_t>(kMulti)) {
            diff = ic.decode(d, mul(kMulti, last_diff[last]), 4);
            extreme_step(diff);
          } else {
            const std::int32_t mm = kMulti - static_cast<std::int32_t>(m);
            if (mm > kMultiMinus) {
              diff = ic.decode(d, mul(mm, last_diff[last]), 5);
            } else {
              diff = ic.decode(d, mul(kMultiMinus, last_diff[last]), 6);
              extreme_step(diff);
            }
          }
          wrap_add(last_time[last], diff);
        } else if (m == kCodeFull) {
          full(d);
        } else if (m > kCodeFull) {
          last = (last + m - kCodeFull) & 3;
          continue;
        }
      }
      break;
    }
    std::memcpy(out, &last_time[last], 8);
  }
};

struct Rgb12 final : ItemDecoder {
  std::array<std::uint16_t, 3> last{};
  SymbolModel used{128};
  std::array<SymbolModel, 6> diff{SymbolModel(256), SymbolModel(256), SymbolModel(256), SymbolModel(256), SymbolModel(256), SymbolModel(256)};
  void init(const std::uint8_t* first) override {
    std::memcpy(last.data(), first, 6);
    used.init(128);
    for (auto& m : diff) m.init(256);
  }
  void decode(Decoder& d, std::uint8_t* out) override {
    std::array<std::uint16_t, 3> c{};
    const std::uint32_t sym = d.symbol(used);
    auto lo = [](std::uint16_t v) { return static_cast<int>(v & 0xFF); };
    auto hi = [](std::uint16_t v) { return static_cast<int>(v >> 8); };
    c[0] = (sym & 1) ? fold(static_cast<int>(d.symbol(diff[0])) + lo(last[0])) : static_cast<std::uint16_t>(lo(last[0]));
    c[0] |= static_cast<std::uint16_t>(((sym & 2) ? fold(static_cast<int>(d.symbol(diff[1])) + hi(last[0])) : hi(last[0])) << 8);
    if (sym & 64) {
      int df = lo(c[0]) - lo(last[0]);
      c[1] = (sym & 4) ? fold(static_cast<int>(d.symbol(diff[2])) + clamp8(df + lo(last[1]))) : static_cast<std::uint16_t>(lo(last[1]));
      if (sym & 16) {
        const int df2 = (df + (lo(c[1]) - lo(last[1]))) / 2;
        c[2] = fold(static_cast<int>(d.symbol(diff[4])) + clamp8(df2 + lo(last[2])));
      } else {
        c[2] = static_cast<std::uint16_t>(lo(last[2]));
      }
      df = hi(c[0]) - hi(last[0]);
      c[1] |= static_cast<std::uint16_t>(((sym & 8) ? fold(static_cast<int>(d.symbol(diff[3])) + clamp8(df + hi(last[1]))) : hi(last[1])) << 8);
      if (sym & 32) {
        const int df2 = (df + (hi(c[1]) - hi(last[1]))) / 2;
        c[2] |= static_cast<std::uint16_t>(fold(static_cast<int>(d.symbol(diff[5])) + clamp8(df2 + hi(last[2]))) << 8);
      } else {
        c[2] |= static_cast<std::uint16_t>(hi(last[2]) << 8);
      }
    } else {
      c[1] = c[0];
      c[2] = c[0];
    }
    last = c;
    std::memcpy(out, c.data(), 6);
  }
};

struct Bytes final : ItemDecoder {
  std::vector<std::uint8_t> last;
  std::vector<SymbolModel> models;
  explicit Bytes(std::size_t n) : last(n), models(n, SymbolModel(256)) {}
  void init(const std::uint8_t* first) override {
    std::memcpy(last.data(), first, last.size());
    for (auto& m : models) m.init(256);
  }
  void decode(Decoder& d, std::uint8_t* out) override {
    for (std::size_t i = 0; i < last.size(); ++i) last[i] = fold(static_cast<int>(last[i]) + static_cast<int>(d.symbol(models[i])));
    std::memcpy(out, last.data(), last.size());
  }
};

// ---------------------------------------------------------------------------------------------------

struct Item {
  std::uint16_t type, size, version;
};

class PointwiseDecoder final : public LazDecoder {
 public:
  PointwiseDecoder(std::FILE* fp, std::filesystem::path file, std::size_t record_length, std::vector<Item> items, std::uint64_t chunk_size,
                   std::vector<std::uint64_t> chunk_points, std::vector<std::uint64_t> chunk_starts, std::vector<std::uint64_t> chunk_bytes)
      : fp_(fp), file_(std::move(file)), record_length_(record_length), items_(std::move(items)), chunk_size_(chunk_size),
        chunk_points_(std::move(chunk_points)), chunk_starts_(std::move(chunk_starts)), chunk_bytes_(std::move(chunk_bytes)) {
    for (const auto& it : items_) {
      switch (it.type) {
        case 6: decoders_.push_back(std::make_unique<Point10>()); break;
        case 7: decoders_.push_back(std::make_unique<GpsTime11>()); break;
        case 8: decoders_.push_back(std::make_unique<Rgb12>()); break;
        default: decoders_.push_back(std::make_unique<Bytes>(it.size)); break;
      }
    }
  }

  Result<void> decode(std::uint8_t* out, std::size_t n) override {
    for (std::size_t k = 0; k < n; ++k, out += record_length_) {
      if (left_in_chunk_ == 0) LITHOSCAN_TRY(next_chunk());
      if (first_) {
        // The chunk's first point is stored raw, then the arithmetic coder starts.
        if (static_cast<std::size_t>(end_ - p_) < record_length_) return fail(Errc::parse_error, "{}: LAZ chunk {} is shorter than one point", file_.string(), chunk_ - 1);
        std::memcpy(out, p_, record_length_);
        std::size_t off = 0;
        for (std::size_t i = 0; i < items_.size(); ++i) {
          decoders_[i]->init(out + off);
          off += items_[i].size;
        }
        p_ += record_length_;
        dec_.start(p_, end_);
        first_ = false;
      } else {
        std::size_t off = 0;
        for (std::size_t i = 0; i < items_.size(); ++i) {
          decoders_[i]->decode(dec_, out + off);
          off += items_[i].size;
        }
        // A coder reading well past its chunk decodes garbage: the chunk or its table is wrong.
        if (dec_.overrun() > 8) {
          return fail(Errc::parse_error, "{}: LAZ chunk {} ends before its {} points (truncated or corrupted)", file_.string(), chunk_ - 1, chunk_points_[chunk_ - 1]);
        }
      }
      --left_in_chunk_;
    }
    return {};
  }

 private:
  Result<void> next_chunk() {
    if (chunk_ >= chunk_starts_.size()) return fail(Errc::parse_error, "{}: the LAZ chunk table holds fewer points than the header", file_.string());
    const std::uint64_t start = chunk_starts_[chunk_], bytes = chunk_bytes_[chunk_];
    buffer_.resize(static_cast<std::size_t>(bytes));
    if (fseeko(fp_, static_cast<off_t>(start), SEEK_SET) != 0 || std::fread(buffer_.data(), 1, buffer_.size(), fp_) != buffer_.size()) {
      return fail(Errc::io_error, "{}: could not read LAZ chunk {} ({} bytes at {})", file_.string(), chunk_, bytes, start);
    }
    p_ = buffer_.data();
    end_ = buffer_.data() + buffer_.size();
    left_in_chunk_ = chunk_points_[chunk_];
    first_ = true;
    ++chunk_;
    return {};
  }

  std::FILE* fp_;
  std::filesystem::path file_;
  std::size_t record_length_;
  std::vector<Item> items_;
  std::uint64_t chunk_size_;
  std::vector<std::uint64_t> chunk_points_, chunk_starts_, chunk_bytes_;
  std::vector<std::unique_ptr<ItemDecoder>> decoders_;
  std::vector<std::uint8_t> buffer_;
  const std::uint8_t* p_ = nullptr;
  const std::uint8_t* end_ = nullptr;
  std::size_t chunk_ = 0;
  std::uint64_t left_in_chunk_ = 0;
  bool first_ = true;
  Decoder dec_;
};

// ---------------------------------------------------------------------------------------------------
// The layered compressor of point formats 6-10 (items version 3): a chunk is its raw first point, the
// number of points, the byte count of every layer, then the layers, each its own arithmetic-coded
// stream. A layer of 0 bytes leaves its field as in the first point. Predictions are kept per scanner
// channel (four contexts).

// Context of a point by (n, r) in formats 6-10: single, first / last of two, first / intermediate /
// last of many (symmetric in its two indices).
constexpr std::uint8_t kReturnMap6[16][16] = {
    {0, 1, 2, 3, 4, 5, 3, 4, 4, 5, 5, 5, 5, 5, 5, 5}, {1, 0, 1, 3, 4, 5, 3, 4, 4, 5, 5, 5, 5, 5, 5, 5}, {2, 1, 2, 4, 5, 5, 4, 5, 5, 5, 5, 5, 5, 5, 5, 5},
    {3, 3, 4, 5, 5, 5, 5, 5, 5, 5, 5, 5, 5, 5, 5, 5}, {4, 4, 5, 5, 5, 5, 5, 5, 5, 5, 5, 5, 5, 5, 5, 5}, {5, 5, 5, 5, 5, 5, 5, 5, 5, 5, 5, 5, 5, 5, 5, 5},
    {3, 3, 4, 5, 5, 5, 5, 5, 5, 5, 5, 5, 5, 5, 5, 5}, {4, 4, 5, 5, 5, 5, 5, 5, 5, 5, 5, 5, 5, 5, 5, 5}, {4, 4, 5, 5, 5, 5, 5, 5, 5, 5, 5, 5, 5, 5, 5, 5},
    {5, 5, 5, 5, 5, 5, 5, 5, 5, 5, 5, 5, 5, 5, 5, 5}, {5, 5, 5, 5, 5, 5, 5, 5, 5, 5, 5, 5, 5, 5, 5, 5}, {5, 5, 5, 5, 5, 5, 5, 5, 5, 5, 5, 5, 5, 5, 5, 5},
    {5, 5, 5, 5, 5, 5, 5, 5, 5, 5, 5, 5, 5, 5, 5, 5}, {5, 5, 5, 5, 5, 5, 5, 5, 5, 5, 5, 5, 5, 5, 5, 5}, {5, 5, 5, 5, 5, 5, 5, 5, 5, 5, 5, 5, 5, 5, 5, 5},
    {5, 5, 5, 5, 5, 5, 5, 5, 5, 5, 5, 5, 5, 5, 5, 5}};
constexpr std::uint32_t return_level8(std::uint32_t n, std::uint32_t r) { return std::min<std::uint32_t>(n > r ? n - r : r - n, 7); }

// One layer: its bytes and the decoder over them (absent when the layer is empty).
struct Layer {
  std::vector<std::uint8_t> bytes;
  Decoder dec;
  bool present = false;
};

// The fields of a format 6-10 base record that the layers predict.
struct P14 {
  std::int32_t x = 0, y = 0, z = 0;
  std::uint16_t intensity = 0;
  std::uint8_t r = 0, n = 0, class_flags = 0, channel = 0, scan_dir = 0, edge = 0, classification = 0, user_data = 0;
  std::int16_t scan_angle = 0;
  std::uint16_t source = 0;
  std::int64_t gps = 0;  // the bits of the double
  bool gps_changed = false;
  void from(const std::uint8_t* p) {
    x = get<std::int32_t>(p), y = get<std::int32_t>(p + 4), z = get<std::int32_t>(p + 8);
    intensity = get<std::uint16_t>(p + 12);
    r = p[14] & 15, n = p[14] >> 4;
    class_flags = p[15] & 15, channel = (p[15] >> 4) & 3, scan_dir = (p[15] >> 6) & 1, edge = p[15] >> 7;
    classification = p[16], user_data = p[17];
    scan_angle = get<std::int16_t>(p + 18);
    source = get<std::uint16_t>(p + 20);
    gps = get<std::int64_t>(p + 22);
  }
  void to(std::uint8_t* p) const {
    std::memcpy(p, &x, 4), std::memcpy(p + 4, &y, 4), std::memcpy(p + 8, &z, 4), std::memcpy(p + 12, &intensity, 2);
    p[14] = static_cast<std::uint8_t>((r & 15) | (n << 4));
    p[15] = static_cast<std::uint8_t>((class_flags & 15) | ((channel & 3) << 4) | ((scan_dir & 1) << 6) | ((edge & 1) << 7));
    p[16] = classification, p[17] = user_data;
    std::memcpy(p + 18, &scan_angle, 2), std::memcpy(p + 20, &source, 2), std::memcpy(p + 22, &gps, 8);
  }
};

struct LayeredItem {
  virtual ~LayeredItem() = default;
  virtual std::size_t layers() const = 0;
  // The first point of a chunk (raw); `channel` is the scanner channel of that point.
  virtual void init(const std::uint8_t* first, std::uint32_t channel) = 0;
  // Decodes the next point; `channel` is the point's scanner channel (POINT14 sets it first).
  virtual void decode(std::vector<Layer>& layers, std::size_t first_layer, std::uint8_t* out, std::uint32_t& channel) = 0;
};

struct Point14 final : LayeredItem {
  static constexpr std::int32_t kMulti = 500, kMultiMinus = -10;
  static constexpr std::uint32_t kCodeFull = kMulti - kMultiMinus + 1, kTotal = kMulti - kMultiMinus + 5;
  struct Context {
    bool used = false;
    P14 last;
    std::array<std::uint16_t, 8> last_intensity{};
    std::array<Median5, 12> dx, dy;
    std::array<std::int32_t, 8> last_z{};
    std::vector<SymbolModel> changed;  // 8
    SymbolModel channel{3}, returns_gps_same{13};
    std::array<std::optional<SymbolModel>, 16> n_returns, r_number;
    IntegerDecoder ic_dx{32, 2}, ic_dy{32, 22}, ic_z{32, 20};
    std::array<std::optional<SymbolModel>, 64> classification, flags, user_data;
    IntegerDecoder ic_intensity{16, 4}, ic_scan_angle{16, 2}, ic_source{16, 1};
    std::uint32_t glast = 0, gnext = 0;
    std::array<std::int64_t, 4> gtime{};
    std::array<std::int32_t, 4> gdiff{}, gextreme{};
    SymbolModel gmulti{kTotal}, g0diff{5};
    IntegerDecoder ic_gps{32, 9};
    void init(const P14& item) {
      used = true;
      last = item;
      last.gps_changed = false;
      last_intensity.fill(item.intensity);
      dx.fill(Median5{}), dy.fill(Median5{});
      last_z.fill(item.z);
      changed.assign(8, SymbolModel(128));
      channel.init(3), returns_gps_same.init(13);
      for (auto& m : n_returns) m.reset();
      for (auto& m : r_number) m.reset();
      ic_dx.reset(), ic_dy.reset(), ic_z.reset(), ic_intensity.reset(), ic_scan_angle.reset(), ic_source.reset(), ic_gps.reset();
      for (auto* a : {&classification, &flags, &user_data}) {
        for (auto& m : *a) m.reset();
      }
      glast = gnext = 0;
      gtime.fill(0), gdiff.fill(0), gextreme.fill(0);
      gtime[0] = item.gps;
      gmulti.init(kTotal), g0diff.init(5);
    }
  };
  std::array<Context, 4> ctx;
  std::uint32_t current = 0;
  static SymbolModel& lazy(std::optional<SymbolModel>& m, std::uint32_t symbols) {
    if (!m) m.emplace(symbols);
    return *m;
  }
  std::size_t layers() const override { return 9; }
  void init(const std::uint8_t* first, std::uint32_t) override {
    P14 p;
    p.from(first);
    for (auto& c : ctx) c.used = false;
    current = p.channel;
    ctx[current].init(p);
  }
  void gps_full(Context& c, Decoder& d) {
    c.gnext = (c.gnext + 1) & 3;
    const auto hi = static_cast<std::uint32_t>(c.ic_gps.decode(d, static_cast<std::int32_t>(static_cast<std::uint64_t>(c.gtime[c.glast]) >> 32), 8));
    c.gtime[c.gnext] = static_cast<std::int64_t>((static_cast<std::uint64_t>(hi) << 32) | d.int32());
    c.glast = c.gnext;
    c.gdiff[c.glast] = 0;
    c.gextreme[c.glast] = 0;
  }
  void gps(Context& c, Decoder& d) {
    auto mul = [](std::int32_t a, std::int32_t b) { return static_cast<std::int32_t>(static_cast<std::uint32_t>(a) * static_cast<std::uint32_t>(b)); };
    for (int guard = 0; guard < 8; ++guard) {
      if (c.gdiff[c.glast] == 0) {
        const std::uint32_t m = d.symbol(c.g0diff);
        if (m == 0) {
          c.gdiff[c.glast] = c.ic_gps.decode(d, 0, 0);
          c.gtime[c.glast] += c.gdiff[c.glast];
          c.gextreme[c.glast] = 0;
        } else if (m == 1) {
          gps_full(c, d);
        } else {
          c.glast = (c.glast + m - 1) & 3;
          continue;
        }
      } else {
        const std::uint32_t m = d.symbol(c.gmulti);
        if (m == 1) {
          c.gtime[c.glast] += c.ic_gps.decode(d, c.gdiff[c.glast], 1);
          c.gextreme[c.glast] = 0;
        } else if (m < kCodeFull) {
          std::int32_t diff;
          auto extreme_step = [&](std::int32_t v) {
            if (++c.gextreme[c.glast] > 3) {
              c.gdiff[c.glast] = v;
              c.gextreme[c.glast] = 0;
            }
          };
          if (m == 0) {
            diff = c.ic_gps.decode(d, 0, 7);
            extreme_step(diff);
          } else if (m < static_cast<std::uint32_t>(kMulti)) {
            diff = c.ic_gps.decode(d, mul(static_cast<std::int32_t>(m), c.gdiff[c.glast]), m < 10 ? 2 : 3);
          } else if (m == static_cast<std::uint32_t>(kMulti)) {
            diff = c.ic_gps.decode(d, mul(kMulti, c.gdiff[c.glast]), 4);
            extreme_step(diff);
          } else {
            const std::int32_t mm = kMulti - static_cast<std::int32_t>(m);
            if (mm > kMultiMinus) {
              diff = c.ic_gps.decode(d, mul(mm, c.gdiff[c.glast]), 5);
            } else {
              diff = c.ic_gps.decode(d, mul(kMultiMinus, c.gdiff[c.glast]), 6);
              extreme_step(diff);
            }
          }
          c.gtime[c.glast] += diff;
        } else if (m == kCodeFull) {
          gps_full(c, d);
        } else {
          c.glast = (c.glast + m - kCodeFull) & 3;
          continue;
        }
      }
      break;
    }
  }
  void decode(std::vector<Layer>& L, std::size_t f, std::uint8_t* out, std::uint32_t& channel_out) override {
    Decoder& xy = L[f].dec;
    Context* c = &ctx[current];
    P14* last = &c->last;
    std::uint32_t lpr = (last->r == 1 ? 1U : 0U) + (last->r >= last->n ? 2U : 0U) + (last->gps_changed ? 4U : 0U);
    const std::uint32_t cv = xy.symbol(c->changed[lpr]);
    if (cv & (1U << 6)) {
      const std::uint32_t diff = xy.symbol(c->channel);
      const std::uint32_t ch = (current + diff + 1) % 4;
      if (!ctx[ch].used) ctx[ch].init(c->last);
      current = ch;
      c = &ctx[current];
      last = &c->last;
      last->channel = static_cast<std::uint8_t>(ch);
    }
    const bool source_change = cv & (1U << 5), gps_change = cv & (1U << 4), angle_change = cv & (1U << 3);
    const std::uint32_t last_n = last->n, last_r = last->r;
    std::uint32_t n = last_n, r = last_r;
    if (cv & (1U << 2)) {
      n = xy.symbol(lazy(c->n_returns[last_n], 16));
      last->n = static_cast<std::uint8_t>(n);
    }
    switch (cv & 3U) {
      case 0: break;
      case 1: r = (last_r + 1) % 16; break;
      case 2: r = (last_r + 15) % 16; break;
      default:
        if (gps_change) r = xy.symbol(lazy(c->r_number[last_r], 16));
        else r = (last_r + xy.symbol(c->returns_gps_same) + 2) % 16;
        break;
    }
    last->r = static_cast<std::uint8_t>(r);
    const std::uint32_t m = kReturnMap6[n][r], l = return_level8(n, r);
    const std::uint32_t cpr = (r == 1 ? 2U : 0U) + (r >= n ? 1U : 0U);
    const std::size_t mi = (m << 1) | (gps_change ? 1U : 0U);
    const std::int32_t dxv = c->ic_dx.decode(xy, c->dx[mi].get(), n == 1 ? 1 : 0);
    last->x = static_cast<std::int32_t>(static_cast<std::uint32_t>(last->x) + static_cast<std::uint32_t>(dxv));
    c->dx[mi].add(dxv);
    std::uint32_t kb = c->ic_dx.k();
    const std::int32_t dyv = c->ic_dy.decode(xy, c->dy[mi].get(), (n == 1 ? 1U : 0U) + (kb < 20 ? (kb & ~1U) : 20U));
    last->y = static_cast<std::int32_t>(static_cast<std::uint32_t>(last->y) + static_cast<std::uint32_t>(dyv));
    c->dy[mi].add(dyv);
    if (L[f + 1].present) {
      kb = (c->ic_dx.k() + c->ic_dy.k()) / 2;
      last->z = c->ic_z.decode(L[f + 1].dec, c->last_z[l], (n == 1 ? 1U : 0U) + (kb < 18 ? (kb & ~1U) : 18U));
      c->last_z[l] = last->z;
    }
    if (L[f + 2].present) {
      const std::uint32_t ccc = ((last->classification & 0x1FU) << 1) + (cpr == 3 ? 1U : 0U);
      last->classification = static_cast<std::uint8_t>(L[f + 2].dec.symbol(lazy(c->classification[ccc], 256)));
    }
    if (L[f + 3].present) {
      const std::uint32_t lf = (std::uint32_t{last->edge} << 5) | (std::uint32_t{last->scan_dir} << 4) | last->class_flags;
      const std::uint32_t fl = L[f + 3].dec.symbol(lazy(c->flags[lf], 64));
      last->edge = (fl >> 5) & 1;
      last->scan_dir = (fl >> 4) & 1;
      last->class_flags = fl & 15;
    }
    if (L[f + 4].present) {
      const std::size_t ii = (cpr << 1) | (gps_change ? 1U : 0U);
      const auto v = static_cast<std::uint16_t>(c->ic_intensity.decode(L[f + 4].dec, c->last_intensity[ii], cpr));
      c->last_intensity[ii] = v;
      last->intensity = v;
    }
    if (L[f + 5].present && angle_change) {
      last->scan_angle = static_cast<std::int16_t>(c->ic_scan_angle.decode(L[f + 5].dec, last->scan_angle, gps_change ? 1 : 0));
    }
    if (L[f + 6].present) last->user_data = static_cast<std::uint8_t>(L[f + 6].dec.symbol(lazy(c->user_data[last->user_data / 4], 256)));
    if (L[f + 7].present && source_change) last->source = static_cast<std::uint16_t>(c->ic_source.decode(L[f + 7].dec, last->source, 0));
    if (L[f + 8].present && gps_change) {
      gps(*c, L[f + 8].dec);
      last->gps = c->gtime[c->glast];
    }
    last->to(out);
    last->gps_changed = gps_change;
    channel_out = current;
  }
};

struct Rgb14 final : LayeredItem {
  bool nir;
  explicit Rgb14(bool with_nir) : nir(with_nir) {}
  struct Context {
    bool used = false;
    Rgb12 rgb;
    std::uint16_t last_nir = 0;
    SymbolModel nir_used{4}, nir0{256}, nir1{256};
  };
  std::array<Context, 4> ctx;
  std::uint32_t current = 0;
  std::size_t layers() const override { return nir ? 2 : 1; }
  void start(Context& c, const std::uint8_t* item) {
    c.used = true;
    c.rgb.init(item);
    c.last_nir = nir ? get<std::uint16_t>(item + 6) : 0;
    c.nir_used.init(4), c.nir0.init(256), c.nir1.init(256);
  }
  void init(const std::uint8_t* first, std::uint32_t channel) override {
    for (auto& c : ctx) c.used = false;
    current = channel;
    start(ctx[current], first);
  }
  void decode(std::vector<Layer>& L, std::size_t f, std::uint8_t* out, std::uint32_t& channel) override {
    if (channel != current) {
      if (!ctx[channel].used) {
        std::uint8_t prev[8];
        std::memcpy(prev, ctx[current].rgb.last.data(), 6);
        std::memcpy(prev + 6, &ctx[current].last_nir, 2);
        start(ctx[channel], prev);
      }
      current = channel;
    }
    Context& c = ctx[current];
    if (L[f].present) c.rgb.decode(L[f].dec, out);
    else std::memcpy(out, c.rgb.last.data(), 6);
    if (nir) {
      if (L[f + 1].present) {
        Decoder& d = L[f + 1].dec;
        const std::uint32_t sym = d.symbol(c.nir_used);
        std::uint16_t v = (sym & 1) ? fold(static_cast<int>(d.symbol(c.nir0)) + (c.last_nir & 0xFF)) : static_cast<std::uint16_t>(c.last_nir & 0xFF);
        v |= static_cast<std::uint16_t>(((sym & 2) ? fold(static_cast<int>(d.symbol(c.nir1)) + (c.last_nir >> 8)) : (c.last_nir >> 8)) << 8);
        c.last_nir = v;
      }
      std::memcpy(out + 6, &c.last_nir, 2);
    }
  }
};

struct Bytes14 final : LayeredItem {
  std::size_t count;
  struct Context {
    bool used = false;
    std::vector<std::uint8_t> last;
    std::vector<SymbolModel> models;
  };
  std::array<Context, 4> ctx;
  std::uint32_t current = 0;
  explicit Bytes14(std::size_t n) : count(n) {}
  std::size_t layers() const override { return count; }
  void start(Context& c, const std::uint8_t* item) {
    c.used = true;
    c.last.assign(item, item + count);
    c.models.assign(count, SymbolModel(256));
  }
  void init(const std::uint8_t* first, std::uint32_t channel) override {
    for (auto& c : ctx) c.used = false;
    current = channel;
    start(ctx[current], first);
  }
  void decode(std::vector<Layer>& L, std::size_t f, std::uint8_t* out, std::uint32_t& channel) override {
    if (channel != current) {
      if (!ctx[channel].used) {
        const std::vector<std::uint8_t> prev = ctx[current].last;
        start(ctx[channel], prev.data());
      }
      current = channel;
    }
    Context& c = ctx[current];
    for (std::size_t i = 0; i < count; ++i) {
      if (L[f + i].present) c.last[i] = fold(static_cast<int>(c.last[i]) + static_cast<int>(L[f + i].dec.symbol(c.models[i])));
    }
    std::memcpy(out, c.last.data(), count);
  }
};

class LayeredDecoder final : public LazDecoder {
 public:
  LayeredDecoder(std::FILE* fp, std::filesystem::path file, std::size_t record_length, std::vector<Item> items, std::vector<std::uint64_t> chunk_points,
                 std::vector<std::uint64_t> chunk_starts, std::vector<std::uint64_t> chunk_bytes)
      : fp_(fp), file_(std::move(file)), record_length_(record_length), items_(std::move(items)), chunk_points_(std::move(chunk_points)),
        chunk_starts_(std::move(chunk_starts)), chunk_bytes_(std::move(chunk_bytes)) {
    for (const auto& it : items_) {
      if (it.type == 10) decoders_.push_back(std::make_unique<Point14>());
      else if (it.type == 11) decoders_.push_back(std::make_unique<Rgb14>(false));
      else if (it.type == 12) decoders_.push_back(std::make_unique<Rgb14>(true));
      else decoders_.push_back(std::make_unique<Bytes14>(it.size));
      total_layers_ += decoders_.back()->layers();
    }
  }

  Result<void> decode(std::uint8_t* out, std::size_t n) override {
    for (std::size_t k = 0; k < n; ++k, out += record_length_) {
      if (left_in_chunk_ == 0) LITHOSCAN_TRY(next_chunk(out));
      else {
        std::uint32_t channel = 0;
        std::size_t off = 0, layer = 0;
        for (std::size_t i = 0; i < items_.size(); ++i) {
          decoders_[i]->decode(layers_, layer, out + off, channel);
          off += items_[i].size;
          layer += decoders_[i]->layers();
        }
        for (const auto& l : layers_) {
          if (l.present && l.dec.overrun() > 8) {
            return fail(Errc::parse_error, "{}: a layer of LAZ chunk {} ends before its {} points (truncated or corrupted)", file_.string(), chunk_ - 1,
                        chunk_points_[chunk_ - 1]);
          }
        }
      }
      --left_in_chunk_;
    }
    return {};
  }

 private:
  // Reads chunk `chunk_`: its first point into `out`, then the layers.
  Result<void> next_chunk(std::uint8_t* out) {
    const std::string name = file_.string();
    if (chunk_ >= chunk_starts_.size()) return fail(Errc::parse_error, "{}: the LAZ chunk table holds fewer points than the header", name);
    const std::uint64_t start = chunk_starts_[chunk_], bytes = chunk_bytes_[chunk_];
    buffer_.resize(static_cast<std::size_t>(bytes));
    if (fseeko(fp_, static_cast<off_t>(start), SEEK_SET) != 0 || std::fread(buffer_.data(), 1, buffer_.size(), fp_) != buffer_.size()) {
      return fail(Errc::io_error, "{}: could not read LAZ chunk {} ({} bytes at {})", name, chunk_, bytes, start);
    }
    const std::size_t head = record_length_ + 4 + 4 * total_layers_;
    if (buffer_.size() < head) return fail(Errc::parse_error, "{}: LAZ chunk {} of {} bytes is shorter than its header", name, chunk_, bytes);
    std::memcpy(out, buffer_.data(), record_length_);
    const std::uint8_t* p = buffer_.data() + record_length_ + 4;  // (the count of points is also in the chunk table)
    std::uint64_t at = head;
    layers_.resize(total_layers_);
    for (std::size_t i = 0; i < total_layers_; ++i) {
      const std::uint32_t size = get<std::uint32_t>(p + 4 * i);
      if (at + size > buffer_.size()) {
        return fail(Errc::parse_error, "{}: layer {} of LAZ chunk {} ({} bytes) passes the end of the chunk ({} bytes)", name, i, chunk_, size, bytes);
      }
      Layer& l = layers_[i];
      l.present = size > 0;
      l.bytes.assign(buffer_.begin() + static_cast<std::ptrdiff_t>(at), buffer_.begin() + static_cast<std::ptrdiff_t>(at + size));
      at += size;
    }
    for (auto& l : layers_) {
      if (l.present) l.dec.start(l.bytes.data(), l.bytes.data() + l.bytes.size());
    }
    const std::uint32_t channel = (out[15] >> 4) & 3;
    std::size_t off = 0;
    for (std::size_t i = 0; i < items_.size(); ++i) {
      decoders_[i]->init(out + off, channel);
      off += items_[i].size;
    }
    left_in_chunk_ = chunk_points_[chunk_];
    ++chunk_;
    return {};
  }

  std::FILE* fp_;
  std::filesystem::path file_;
  std::size_t record_length_;
  std::vector<Item> items_;
  std::vector<std::uint64_t> chunk_points_, chunk_starts_, chunk_bytes_;
  std::vector<std::unique_ptr<LayeredItem>> decoders_;
  std::size_t total_layers_ = 0;
  std::vector<Layer> layers_;
  std::vector<std::uint8_t> buffer_;
  std::size_t chunk_ = 0;
  std::uint64_t left_in_chunk_ = 0;
};

}  // namespace

Result<std::unique_ptr<LazDecoder>> LazDecoder::create(std::FILE* fp, const std::filesystem::path& file, const LasHeader& header,
                                                        const std::vector<LasVlr>& vlrs, std::uint64_t file_size) {
  const std::string name = file.string();
  auto bad = [&](std::string why) { return fail(Errc::parse_error, "{}: {}", name, why); };
  const LasVlr* vlr = nullptr;
  for (const auto& v : vlrs) {
    if (v.user_id == "laszip encoded" && v.record_id == 22204) vlr = &v;
  }
  if (!vlr) return bad("the point format is marked compressed but there is no LASzip VLR ('laszip encoded' 22204)");
  const auto& d = vlr->data;
  if (d.size() < 34) return bad(fmt::format("the LASzip VLR holds {} bytes (34 at least)", d.size()));
  const std::uint16_t compressor = get<std::uint16_t>(d.data()), coder = get<std::uint16_t>(d.data() + 2);
  const std::uint32_t chunk_size = get<std::uint32_t>(d.data() + 12);
  const std::uint16_t num_items = get<std::uint16_t>(d.data() + 32);
  if (d.size() < 34 + 6U * num_items) return bad(fmt::format("the LASzip VLR lists {} items in {} bytes", num_items, d.size()));
  if (coder != 0) return bad(fmt::format("LASzip coder {} is unknown (0: arithmetic)", coder));
  std::vector<Item> items;
  std::size_t total = 0;
  for (std::uint16_t i = 0; i < num_items; ++i) {
    const std::uint8_t* p = d.data() + 34 + 6 * i;
    items.push_back({get<std::uint16_t>(p), get<std::uint16_t>(p + 2), get<std::uint16_t>(p + 4)});
    total += items.back().size;
  }
  if (compressor < 1 || compressor > 3) return bad(fmt::format("LASzip compressor {} is unknown", compressor));
  const bool layered = compressor == 3;
  if (total != header.record_length) return bad(fmt::format("the LASzip items add up to {} bytes, the records have {}", total, header.record_length));
  for (std::size_t i = 0; i < items.size(); ++i) {
    const auto& it = items[i];
    const bool known = layered ? (it.type == 10 && it.size == 30 && i == 0) || (it.type == 11 && it.size == 6) || (it.type == 12 && it.size == 8) ||
                                     (it.type == 14 && it.size >= 1)
                               : (it.type == 6 && it.size == 20) || (it.type == 7 && it.size == 8) || (it.type == 8 && it.size == 6) || (it.type == 0 && it.size >= 1);
    if (!known) {
      return fail(Errc::not_supported, "{}: LASzip item type {} ({} bytes) is not decoded by this reader ({})", name, it.type, it.size,
                  layered ? "POINT14, RGB14, RGBNIR14, BYTE14" : "POINT10, GPSTIME11, RGB12, BYTE");
    }
    if (it.version != (layered ? 3 : 2)) {
      return fail(Errc::not_supported, "{}: LASzip item type {} version {} is not decoded by this reader (version {} only)", name, it.type, it.version,
                  layered ? 3 : 2);
    }
  }
  const std::uint64_t end_of_points = header.evlr_count > 0 && header.evlr_offset > header.offset_to_points ? header.evlr_offset : file_size;
  std::vector<std::uint64_t> points, starts, bytes;
  if (compressor == 1) {
    // Point-wise without chunks: one stream from the start of the points.
    points.push_back(header.point_count);
    starts.push_back(header.offset_to_points);
    bytes.push_back(end_of_points - header.offset_to_points);
  } else {
    std::uint8_t b[8];
    if (header.offset_to_points + 8 > file_size || fseeko(fp, static_cast<off_t>(header.offset_to_points), SEEK_SET) != 0 || std::fread(b, 1, 8, fp) != 8) {
      return bad("the LAZ chunk table offset cannot be read (truncated)");
    }
    std::int64_t table = get<std::int64_t>(b);
    if (table == -1) {  // written to a stream: the offset is in the last 8 bytes
      if (fseeko(fp, static_cast<off_t>(file_size - 8), SEEK_SET) != 0 || std::fread(b, 1, 8, fp) != 8) return bad("the LAZ chunk table offset cannot be read");
      table = get<std::int64_t>(b);
    }
    const std::uint64_t data_start = header.offset_to_points + 8;
    if (table < static_cast<std::int64_t>(data_start) || static_cast<std::uint64_t>(table) + 8 > file_size) {
      return bad(fmt::format("the LAZ chunk table at {} is outside the file ({} bytes)", table, file_size));
    }
    if (fseeko(fp, static_cast<off_t>(table), SEEK_SET) != 0 || std::fread(b, 1, 8, fp) != 8) return bad("the LAZ chunk table cannot be read");
    const std::uint32_t version = get<std::uint32_t>(b), count = get<std::uint32_t>(b + 4);
    if (version != 0) return bad(fmt::format("LAZ chunk table version {} is unknown", version));
    const std::uint64_t table_bytes = file_size - static_cast<std::uint64_t>(table) - 8;
    const bool variable = chunk_size == std::numeric_limits<std::uint32_t>::max();
    if (!variable && chunk_size == 0) return bad("the LASzip chunk size is 0");
    const std::uint64_t needed = variable ? header.point_count : (header.point_count + chunk_size - 1) / chunk_size;
    // Each chunk holds at least one raw point; each table entry takes at least a bit.
    if (count > (static_cast<std::uint64_t>(table) - data_start) / header.record_length + 1 || count > table_bytes * 8 + 1) {
      return bad(fmt::format("the LAZ chunk table lists {} chunks, more than the file can hold", count));
    }
    if (!variable && count != needed) return bad(fmt::format("the LAZ chunk table lists {} chunks; {} points in chunks of {} need {}", count, header.point_count, chunk_size, needed));
    std::vector<std::uint8_t> tb(static_cast<std::size_t>(table_bytes));
    if (!tb.empty() && std::fread(tb.data(), 1, tb.size(), fp) != tb.size()) return bad("the LAZ chunk table cannot be read");
    Decoder dec;
    dec.start(tb.data(), tb.data() + tb.size());
    IntegerDecoder ic(32, 2);
    std::int32_t prev_points = 0, prev_bytes = 0;
    std::uint64_t at = data_start, total_points = 0;
    for (std::uint32_t i = 0; i < count; ++i) {
      std::uint64_t np = chunk_size;
      if (variable) {
        prev_points = ic.decode(dec, prev_points, 0);
        np = static_cast<std::uint32_t>(prev_points);
      }
      prev_bytes = ic.decode(dec, prev_bytes, 1);
      const auto nb = static_cast<std::uint32_t>(prev_bytes);
      if (at + nb > static_cast<std::uint64_t>(table)) {
        return bad(fmt::format("LAZ chunk {} of {} bytes at {} passes the chunk table at {} (a chunk table pointing past the end)", i, nb, at, table));
      }
      if (!variable && i + 1 == count) np = header.point_count - total_points;
      points.push_back(np);
      starts.push_back(at);
      bytes.push_back(nb);
      at += nb;
      total_points += np;
    }
    if (dec.overrun() > 8) return bad("the LAZ chunk table is cut short");
    if (total_points < header.point_count) {
      return bad(fmt::format("the LAZ chunks hold {} points, the header declares {}", total_points, header.point_count));
    }
  }
  // A compressed point costs at least a few hundredths of a bit (the adaptive models cap a symbol's
  // probability), so a chunk claiming more than 1,000 points a byte lies: refused before decoding, which
  // bounds the time and memory a file can ask for by its size.
  for (std::size_t i = 0; i < points.size(); ++i) {
    if (points[i] > bytes[i] * 1000 + 1) {
      return bad(fmt::format("LAZ chunk {} claims {} points in {} bytes (a wrong point count or chunk table)", i, points[i], bytes[i]));
    }
  }
  if (layered) {
    return std::unique_ptr<LazDecoder>(std::make_unique<LayeredDecoder>(fp, file, header.record_length, std::move(items), std::move(points),
                                                                        std::move(starts), std::move(bytes)));
  }
  return std::unique_ptr<LazDecoder>(std::make_unique<PointwiseDecoder>(fp, file, header.record_length, std::move(items), chunk_size, std::move(points),
                                                                        std::move(starts), std::move(bytes)));
}

}  // namespace lithoscan::formats
