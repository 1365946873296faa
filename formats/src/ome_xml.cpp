// SPDX-License-Identifier: GPL-3.0-or-later
#include "lithoscan/formats/ome_xml.hpp"

#include <algorithm>
#include <charconv>
#include <cstring>
#include <ctime>
#include <cmath>
#include <map>

#include <fmt/format.h>

#include "lithoscan/core/files.hpp"
#include "lithoscan/core/version.hpp"

namespace lithoscan::formats {
namespace {

std::string number(double v) { return fmt::format("{:.10g}", v); }

// One start tag's attributes: <prefix:Name a="1" b='2'>
std::map<std::string, std::string> attributes(std::string_view tag) {
  std::map<std::string, std::string> out;
  std::size_t i = tag.find_first_of(" \t\r\n");
  while (i != std::string_view::npos && i < tag.size()) {
    while (i < tag.size() && std::isspace(static_cast<unsigned char>(tag[i]))) ++i;
    const std::size_t eq = tag.find('=', i);
    if (eq == std::string_view::npos) break;
    std::string name(tag.substr(i, eq - i));
    while (!name.empty() && std::isspace(static_cast<unsigned char>(name.back()))) name.pop_back();
    std::size_t q = eq + 1;
    while (q < tag.size() && std::isspace(static_cast<unsigned char>(tag[q]))) ++q;
    if (q >= tag.size() || (tag[q] != '"' && tag[q] != '\'')) break;
    const char quote = tag[q];
    const std::size_t end = tag.find(quote, q + 1);
    if (end == std::string_view::npos) break;
    out[name] = std::string(tag.substr(q + 1, end - q - 1));
    i = end + 1;
  }
  return out;
}

// Finds the next start tag <Name or <prefix:Name at or after `from`; returns [begin, end) of the tag.
std::optional<std::pair<std::size_t, std::size_t>> find_tag(std::string_view xml, std::string_view name, std::size_t from) {
  std::size_t pos = from;
  while ((pos = xml.find('<', pos)) != std::string_view::npos) {
    std::size_t n = pos + 1;
    std::size_t colon = n;
    while (colon < xml.size() && (std::isalnum(static_cast<unsigned char>(xml[colon])) || xml[colon] == '_')) ++colon;
    if (colon < xml.size() && xml[colon] == ':') n = colon + 1;
    if (xml.substr(n, name.size()) == name) {
      const char after = n + name.size() < xml.size() ? xml[n + name.size()] : '>';
      if (after == ' ' || after == '>' || after == '/' || after == '\t' || after == '\n' || after == '\r') {
        const std::size_t end = xml.find('>', pos);
        if (end == std::string_view::npos) return std::nullopt;
        return std::make_pair(pos, end + 1);
      }
    }
    ++pos;
  }
  return std::nullopt;
}

double to_um(double v, std::string_view unit) {
  if (unit.empty() || unit == "µm" || unit == "um" || unit == "micron" || unit == "\xC2\xB5m") return v;
  if (unit == "nm") return v * 1e-3;
  if (unit == "mm") return v * 1e3;
  if (unit == "cm") return v * 1e4;
  if (unit == "m") return v * 1e6;
  if (unit == "Å") return v * 1e-4;
  return v;
}

// A count or index from an attribute as a whole number in [lo, hi]: NaN, negative and huge values
// were cast to unsigned as they were (undefined; found by tests/fuzz, regressions/ome_xml/).
std::uint32_t bounded_u32(double v, double lo, double hi) {
  if (!(v >= lo)) return static_cast<std::uint32_t>(lo);
  return static_cast<std::uint32_t>(std::min(v, hi));
}

std::optional<double> parse_double(const std::map<std::string, std::string>& a, const std::string& key) {
  auto it = a.find(key);
  if (it == a.end()) return std::nullopt;
  double v = 0;
  const auto& s = it->second;
  auto [p, ec] = std::from_chars(s.data(), s.data() + s.size(), v);
  if (ec != std::errc() || !std::isfinite(v)) return std::nullopt;
  return v;
}

}  // namespace

std::string xml_escape(std::string_view text) {
  std::string out;
  out.reserve(text.size());
  for (char c : text) {
    switch (c) {
      case '&': out += "&amp;"; break;
      case '<': out += "&lt;"; break;
      case '>': out += "&gt;"; break;
      case '"': out += "&quot;"; break;
      case '\'': out += "&apos;"; break;
      default: out += c;
    }
  }
  return out;
}

std::string make_ome_xml(const OmeMetadata& m) {
  const char* um = "\xC2\xB5m";  // µm, as the OME schema spells the unit
  std::string x;
  x.reserve(4096 + m.planes.size() * 120);
  x += "<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n";
  x += fmt::format(
      "<OME xmlns=\"http://www.openmicroscopy.org/Schemas/OME/2016-06\" "
      "xmlns:xsi=\"http://www.w3.org/2001/XMLSchema-instance\" "
      "xsi:schemaLocation=\"http://www.openmicroscopy.org/Schemas/OME/2016-06 "
      "http://www.openmicroscopy.org/Schemas/OME/2016-06/ome.xsd\" Creator=\"{} {}\">",
      kProjectName, kVersion);
  const bool instrument = !m.objective_name.empty() || m.laser_nm.has_value() || !m.microscope_model.empty();
  if (instrument) {
    x += "<Instrument ID=\"Instrument:0\">";
    if (!m.microscope_model.empty()) x += fmt::format("<Microscope Model=\"{}\" Type=\"Upright\"/>", xml_escape(m.microscope_model));
    if (m.laser_nm) {
      x += fmt::format("<Laser ID=\"LightSource:0\" Wavelength=\"{}\" WavelengthUnit=\"nm\"/>", number(*m.laser_nm));
    }
    if (!m.objective_name.empty()) {
      x += fmt::format("<Objective ID=\"Objective:0\" Model=\"{}\"", xml_escape(m.objective_name));
      if (m.objective_magnification) x += fmt::format(" NominalMagnification=\"{}\"", number(*m.objective_magnification));
      if (m.objective_na) x += fmt::format(" LensNA=\"{}\"", number(*m.objective_na));
      if (!m.objective_immersion.empty()) {
        std::string imm = m.objective_immersion;
        if (imm == "air") imm = "Air";
        else if (imm == "oil") imm = "Oil";
        else if (imm == "water") imm = "Water";
        else if (imm == "glycerol") imm = "Glycerol";
        else imm = "Other";
        x += fmt::format(" Immersion=\"{}\"", imm);
      }
      x += "/>";
    }
    x += "</Instrument>";
  }
  x += fmt::format("<Image ID=\"Image:0\" Name=\"{}\">", xml_escape(m.image_name));
  x += fmt::format("<AcquisitionDate>{}</AcquisitionDate>", utc_timestamp(m.acquisition_date).substr(0, 19));
  if (instrument) x += "<InstrumentRef ID=\"Instrument:0\"/>";
  if (!m.objective_name.empty()) x += "<ObjectiveSettings ID=\"Objective:0\"/>";
  x += fmt::format(
      "<Pixels ID=\"Pixels:0\" DimensionOrder=\"{}\" Type=\"{}\" SignificantBits=\"{}\" SizeX=\"{}\" SizeY=\"{}\" "
      "SizeZ=\"{}\" SizeC=\"{}\" SizeT=\"1\" PhysicalSizeX=\"{}\" PhysicalSizeXUnit=\"{}\" PhysicalSizeY=\"{}\" "
      "PhysicalSizeYUnit=\"{}\" PhysicalSizeZ=\"{}\" PhysicalSizeZUnit=\"{}\" BigEndian=\"false\" Interleaved=\"false\">",
      m.dimension_order, pixel_type_name(m.pixel_type), static_cast<int>(m.significant_bits), m.width, m.height,
      std::max<std::uint32_t>(m.slices, 1), std::max<std::size_t>(m.channels.size(), 1), number(m.voxel.x_um), um,
      number(m.voxel.y_um), um, number(m.voxel.z_um), um);
  for (std::size_t c = 0; c < m.channels.size(); ++c) {
    x += fmt::format("<Channel ID=\"Channel:0:{}\" Name=\"{}\" SamplesPerPixel=\"1\"", c, xml_escape(m.channels[c].name));
    if (m.channels[c].excitation_nm) {
      x += fmt::format(" ExcitationWavelength=\"{}\" ExcitationWavelengthUnit=\"nm\"", number(*m.channels[c].excitation_nm));
    }
    x += m.laser_nm ? "><LightSourceSettings ID=\"LightSource:0\"/></Channel>" : "/>";
  }
  const std::size_t planes = static_cast<std::size_t>(m.slices) * std::max<std::size_t>(m.channels.size(), 1);
  x += fmt::format("<TiffData IFD=\"0\" PlaneCount=\"{}\"/>", planes);
  for (const auto& p : m.planes) {
    x += fmt::format("<Plane TheZ=\"{}\" TheC=\"{}\" TheT=\"0\" DeltaT=\"{:.6f}\" DeltaTUnit=\"s\" ", p.the_z, p.the_c,
                     p.delta_t_s);
    if (p.position_x_um) x += fmt::format("PositionX=\"{}\" PositionXUnit=\"{}\" ", number(*p.position_x_um), um);
    if (p.position_y_um) x += fmt::format("PositionY=\"{}\" PositionYUnit=\"{}\" ", number(*p.position_y_um), um);
    x += fmt::format("PositionZ=\"{}\" PositionZUnit=\"{}\"/>", number(p.position_z_um), um);
  }
  x += "</Pixels>";
  if (!m.annotations.empty()) x += "<AnnotationRef ID=\"Annotation:0\"/>";
  x += "</Image>";
  if (!m.annotations.empty()) {
    x += "<StructuredAnnotations><MapAnnotation ID=\"Annotation:0\" "
         "Namespace=\"lithoscan.org/acquisition\"><Value>";
    for (const auto& [k, v] : m.annotations) x += fmt::format("<M K=\"{}\">{}</M>", xml_escape(k), xml_escape(v));
    x += "</Value></MapAnnotation></StructuredAnnotations>";
  }
  x += "</OME>\n";
  return x;
}

std::size_t ome_xml_capacity(const OmeMetadata& meta, std::uint32_t slices) {
  OmeMetadata m = meta;
  m.slices = slices;
  m.planes.clear();
  const std::size_t fixed = make_ome_xml(m).size();
  // A Plane element is at most ~190 bytes with 9-digit indices and long numbers.
  // PositionX and PositionY with their units add at most ~100 bytes.
  const std::size_t per_plane = meta.plane_positions_xy ? 300 : 200;
  return fixed + static_cast<std::size_t>(slices) * std::max<std::size_t>(m.channels.size(), 1) * per_plane + 1024;
}

Result<OmeMetadata> parse_ome_xml(std::string_view xml) {
  if (xml.find("OME") == std::string_view::npos) return fail(Errc::parse_error, "not OME-XML (no OME element)");
  const auto pixels = find_tag(xml, "Pixels", 0);
  if (!pixels) return fail(Errc::parse_error, "OME-XML without a Pixels element");
  const auto a = attributes(xml.substr(pixels->first, pixels->second - pixels->first));
  OmeMetadata m;
  auto get_u32 = [&](const char* key) -> Result<std::uint32_t> {
    auto v = parse_double(a, key);
    if (!v || *v < 1 || *v > 4.0e9) return fail(Errc::parse_error, "OME-XML Pixels lacks a valid {}", key);
    return static_cast<std::uint32_t>(*v);
  };
  auto sx = get_u32("SizeX");
  if (!sx) return fail(sx.error());
  auto sy = get_u32("SizeY");
  if (!sy) return fail(sy.error());
  auto sz = get_u32("SizeZ");
  if (!sz) return fail(sz.error());
  m.width = *sx;
  m.height = *sy;
  m.slices = *sz;
  if (auto it = a.find("DimensionOrder"); it != a.end()) m.dimension_order = it->second;
  if (auto it = a.find("Type"); it != a.end()) {
    if (it->second == "uint8") m.pixel_type = PixelType::u8;
    else if (it->second == "uint16") m.pixel_type = PixelType::u16;
    else return fail(Errc::not_supported, "OME pixel type '{}' is not supported (uint8 and uint16 are)", it->second);
  }
  auto unit = [&](const char* key) {
    auto it = a.find(key);
    return it == a.end() ? std::string() : it->second;
  };
  if (auto v = parse_double(a, "PhysicalSizeX")) m.voxel.x_um = to_um(*v, unit("PhysicalSizeXUnit"));
  else m.voxel.x_um = std::nan("");
  if (auto v = parse_double(a, "PhysicalSizeY")) m.voxel.y_um = to_um(*v, unit("PhysicalSizeYUnit"));
  else m.voxel.y_um = std::nan("");
  if (auto v = parse_double(a, "PhysicalSizeZ")) m.voxel.z_um = to_um(*v, unit("PhysicalSizeZUnit"));
  else m.voxel.z_um = std::nan("");
  std::uint32_t size_c = 1;
  if (auto v = parse_double(a, "SizeC")) {
    // Every channel gets an entry (named or "channelN"): a SizeC of a billion spent seconds and
    // gigabytes on names (found by tests/fuzz, regressions/ome_xml/).
    if (*v > 65535.0) return fail(Errc::parse_error, "OME-XML Pixels SizeC {} is more than 65535 channels", *v);
    size_c = bounded_u32(*v, 1.0, 65535.0);
  }
  std::size_t pos = pixels->second;
  while (auto ch = find_tag(xml, "Channel", pos)) {
    const auto ca = attributes(xml.substr(ch->first, ch->second - ch->first));
    OmeChannel c;
    if (auto it = ca.find("Name"); it != ca.end()) c.name = it->second;
    c.excitation_nm = parse_double(ca, "ExcitationWavelength");
    m.channels.push_back(c);
    pos = ch->second;
    if (m.channels.size() >= size_c) break;
  }
  while (m.channels.size() < size_c) m.channels.push_back({fmt::format("channel{}", m.channels.size()), std::nullopt});

  // What Lithoscan itself writes, so that a writer reopening its own file keeps every field.
  if (auto image = find_tag(xml, "Image", 0)) {
    const auto ia = attributes(xml.substr(image->first, image->second - image->first));
    if (auto it = ia.find("Name"); it != ia.end()) m.image_name = it->second;
  }
  if (auto date = find_tag(xml, "AcquisitionDate", 0)) {
    const auto end = xml.find('<', date->second);
    if (end != std::string_view::npos) {
      const std::string text(xml.substr(date->second, end - date->second));
      std::tm tm{};
      if (::strptime(text.c_str(), "%Y-%m-%dT%H:%M:%S", &tm) != nullptr) {
        // Only dates system_clock can hold (about 1678 to 2262 with nanoseconds): a year like 4052
        // overflowed the conversion (found by tests/fuzz, regressions/ome_xml/).
        const std::time_t t = ::timegm(&tm);
        constexpr auto limit = std::chrono::duration_cast<std::chrono::seconds>(std::chrono::system_clock::duration::max()).count() - 1;
        if (t > -limit && t < limit) m.acquisition_date = std::chrono::system_clock::from_time_t(t);
      }
    }
  }
  if (auto micro = find_tag(xml, "Microscope", 0)) {
    const auto ma = attributes(xml.substr(micro->first, micro->second - micro->first));
    if (auto it = ma.find("Model"); it != ma.end()) m.microscope_model = it->second;
  }
  if (auto laser = find_tag(xml, "Laser", 0)) {
    m.laser_nm = parse_double(attributes(xml.substr(laser->first, laser->second - laser->first)), "Wavelength");
  }
  if (auto obj = find_tag(xml, "Objective", 0)) {
    const auto oa = attributes(xml.substr(obj->first, obj->second - obj->first));
    if (auto it = oa.find("Model"); it != oa.end()) m.objective_name = it->second;
    m.objective_magnification = parse_double(oa, "NominalMagnification");
    m.objective_na = parse_double(oa, "LensNA");
    if (auto it = oa.find("Immersion"); it != oa.end()) {
      m.objective_immersion = it->second;
      for (auto& ch : m.objective_immersion) ch = static_cast<char>(std::tolower(static_cast<unsigned char>(ch)));
    }
  }
  if (auto sb = parse_double(a, "SignificantBits")) m.significant_bits = static_cast<std::uint8_t>(bounded_u32(*sb, 0.0, 255.0));
  else m.significant_bits = m.pixel_type == PixelType::u8 ? 8 : 16;
  pos = pixels->second;
  while (auto plane = find_tag(xml, "Plane", pos)) {
    const auto pa = attributes(xml.substr(plane->first, plane->second - plane->first));
    OmePlane p;
    p.the_z = bounded_u32(parse_double(pa, "TheZ").value_or(0), 0.0, 4.0e9);
    p.the_c = bounded_u32(parse_double(pa, "TheC").value_or(0), 0.0, 4.0e9);
    p.position_z_um = to_um(parse_double(pa, "PositionZ").value_or(0), pa.count("PositionZUnit") ? pa.at("PositionZUnit") : "");
    p.delta_t_s = parse_double(pa, "DeltaT").value_or(0);
    if (auto v = parse_double(pa, "PositionX")) p.position_x_um = to_um(*v, pa.count("PositionXUnit") ? pa.at("PositionXUnit") : "");
    if (auto v = parse_double(pa, "PositionY")) p.position_y_um = to_um(*v, pa.count("PositionYUnit") ? pa.at("PositionYUnit") : "");
    if (p.position_x_um || p.position_y_um) m.plane_positions_xy = true;
    m.planes.push_back(p);
    pos = plane->second;
  }
  pos = 0;
  while (auto entry = find_tag(xml, "M", pos)) {
    const auto ea = attributes(xml.substr(entry->first, entry->second - entry->first));
    const auto end = xml.find('<', entry->second);
    if (end == std::string_view::npos) break;
    auto unescape = [](std::string t) {
      const std::pair<const char*, const char*> table[] = {{"&lt;", "<"}, {"&gt;", ">"}, {"&quot;", "\""}, {"&apos;", "'"}, {"&amp;", "&"}};
      for (const auto& [from, to] : table) {
        for (std::size_t i = t.find(from); i != std::string::npos; i = t.find(from, i + 1)) t.replace(i, std::strlen(from), to);
      }
      return t;
    };
    if (auto it = ea.find("K"); it != ea.end()) {
      m.annotations.emplace_back(unescape(it->second), unescape(std::string(xml.substr(entry->second, end - entry->second))));
    }
    pos = entry->second;
  }
  return m;
}

}  // namespace lithoscan::formats
