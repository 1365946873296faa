// SPDX-License-Identifier: GPL-3.0-or-later
// Replays a harness's committed inputs without libFuzzer: `fuzz_replay <harness> [--min N] DIR|FILE...`
// runs the harness's LLVMFuzzerTestOneInput (renamed lithoscan_fuzz_<harness> in this build) once on
// every file of the directories (or files) given, in name order, so that the sanitizer build checks the seed
// corpus and every crash kept in tests/fuzz/regressions/ in seconds. `--min N`: fail unless at least N
// inputs were run (a corpus that went missing must not pass unnoticed).
#include <algorithm>
#include <cstddef>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <string>
#include <vector>

#include <string_view>
#include <utility>

using Harness = int (*)(const std::uint8_t*, std::size_t);
const std::vector<std::pair<std::string_view, Harness>>& lithoscan_fuzz_harnesses();  // replay_table.cpp

namespace fs = std::filesystem;

int main(int argc, char** argv) {
  Harness harness = nullptr;
  for (const auto& [name, fn] : lithoscan_fuzz_harnesses()) {
    if (argc > 1 && name == argv[1]) harness = fn;
  }
  if (!harness) {
    std::fprintf(stderr, "usage: fuzz_replay <harness> [--min N] DIR|FILE...; harnesses:");
    for (const auto& h : lithoscan_fuzz_harnesses()) std::fprintf(stderr, " %.*s", static_cast<int>(h.first.size()), h.first.data());
    std::fprintf(stderr, "\n");
    return 2;
  }
  std::size_t min_inputs = 1;
  std::vector<fs::path> files;
  for (int i = 2; i < argc; ++i) {
    const std::string arg = argv[i];
    if (arg == "--min" && i + 1 < argc) {
      min_inputs = static_cast<std::size_t>(std::strtoull(argv[++i], nullptr, 10));
      continue;
    }
    std::error_code ec;
    if (fs::is_directory(arg, ec)) {
      for (const auto& entry : fs::directory_iterator(arg)) {
        const auto name = entry.path().filename().string();
        if (entry.is_regular_file() && !name.empty() && name.front() != '.' && name != "README.md") files.push_back(entry.path());
      }
    } else if (fs::is_regular_file(arg, ec)) {
      files.emplace_back(arg);
    } else if (!fs::exists(arg, ec)) {
      std::fprintf(stderr, "replay: %s does not exist (skipped)\n", arg.c_str());
    }
  }
  std::sort(files.begin(), files.end());
  for (const auto& f : files) {
    std::ifstream in(f, std::ios::binary);
    const std::vector<char> bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
    if (!in.eof() && in.fail()) {
      std::fprintf(stderr, "replay: cannot read %s\n", f.c_str());
      return 1;
    }
    std::fprintf(stderr, "replay: %s (%zu bytes)\n", f.c_str(), bytes.size());
    harness(reinterpret_cast<const std::uint8_t*>(bytes.data()), bytes.size());
  }
  std::printf("replay: %zu inputs, no crash\n", files.size());
  if (files.size() < min_inputs) {
    std::fprintf(stderr, "replay: only %zu inputs, at least %zu expected\n", files.size(), min_inputs);
    return 1;
  }
  return 0;
}
