// SPDX-License-Identifier: GPL-3.0-or-later
// The OME-XML parser (formats/src/ome_xml.cpp), and its writer on what it accepted.
#include "fuzz_support.hpp"
#include "lithoscan/formats/ome_xml.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  using namespace lithoscan::formats;
  auto meta = parse_ome_xml(lithoscan::fuzz::as_text(data, size));
  if (meta) {
    const auto xml = make_ome_xml(*meta);
    (void)parse_ome_xml(xml);
  }
  return 0;
}
