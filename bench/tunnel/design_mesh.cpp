// SPDX-License-Identifier: GPL-3.0-or-later
// tunnel_design_mesh DESIGN.yaml OUT.ply [STEP_M]: the design surface as a triangle mesh with normals
// pointing out of the tunnel, the reference for CloudCompare's signed cloud-to-mesh distance (C2M)
// that BENCHMARKS.md compares our deviations against.
#include <cstdio>
#include <cstdlib>

#include "lithoscan/formats/ply.hpp"
#include "lithoscan/models/tunnel_design.hpp"

int main(int argc, char** argv) {
  using namespace lithoscan;
  if (argc < 3) {
    std::fprintf(stderr, "usage: tunnel_design_mesh DESIGN.yaml OUT.ply [STEP_M]\n");
    return 2;
  }
  const double step = argc > 3 ? std::atof(argv[3]) : 0.05;
  auto design = load_tunnel_design(argv[1]);
  if (!design) {
    std::fprintf(stderr, "tunnel_design_mesh: %s\n", design.error().message.c_str());
    return 2;
  }
  const double length = design->length(), surface = design->profile.surface_length();
  const int ns = static_cast<int>(std::ceil(length / step)), nu = static_cast<int>(std::ceil(surface / step));
  TriangleMesh m;
  for (int i = 0; i <= ns; ++i) {
    for (int j = 0; j <= nu; ++j) m.vertices.push_back(design->surface_point(length * i / ns, surface * j / nu, 0.0));
  }
  auto id = [&](int i, int j) { return static_cast<std::uint32_t>(i * (nu + 1) + j); };
  for (int i = 0; i < ns; ++i) {
    for (int j = 0; j < nu; ++j) {
      // Counter-clockwise in (chainage, developed length): the normal points out of the tunnel.
      m.faces.push_back({id(i, j), id(i + 1, j), id(i + 1, j + 1)});
      m.faces.push_back({id(i, j), id(i + 1, j + 1), id(i, j + 1)});
    }
  }
  if (auto r = formats::write_ply(argv[2], m); !r) {
    std::fprintf(stderr, "tunnel_design_mesh: %s\n", r.error().message.c_str());
    return 1;
  }
  return 0;
}
