// SPDX-License-Identifier: GPL-3.0-or-later
// The tunnel lidar path end to end, as a survey engineer runs it: `lithoscan scan` on the udp-lidar
// profile receives VLP-16 packets over UDP on 127.0.0.1 from lithoscan-vlp16-sim (an analytic 3 m tunnel
// with a floor), stores the sectors and processes them live against the tunnel's design
// (config/designs/vlp16-sim-tunnel.yaml). The wall must come out on the design within the sensor's
// 2 mm distance resolution, and the floor must be filtered out.
#include <gtest/gtest.h>

#include <netinet/in.h>
#include <sys/socket.h>
#include <unistd.h>

#include <regex>

#include <nlohmann/json.hpp>

#include "lithoscan/formats/ply.hpp"
#include "test_support.hpp"

using namespace lithoscan;

namespace {

// A UDP port that was free a moment ago on 127.0.0.1.
int free_udp_port() {
  const int fd = ::socket(AF_INET, SOCK_DGRAM, 0);
  sockaddr_in a{};
  a.sin_family = AF_INET;
  a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  a.sin_port = 0;
  socklen_t len = sizeof a;
  if (::bind(fd, reinterpret_cast<sockaddr*>(&a), sizeof a) != 0 || ::getsockname(fd, reinterpret_cast<sockaddr*>(&a), &len) != 0) {
    ::close(fd);
    return -1;
  }
  ::close(fd);
  return ntohs(a.sin_port);
}

}  // namespace

TEST(LidarTunnel, AScanFromTheVlp16IsProcessedLiveIntoADeviationMapOnTheDesign) {
  test::TempDir dir;
  const int port = free_udp_port();
  ASSERT_GT(port, 0);
  // The shipped profile, bound to loopback on the free port (the rest as shipped, its scan: plan included).
  std::string profile = test::read_text(test::source_dir() / "config/tunnel-vlp16.yaml");
  profile = std::regex_replace(profile, std::regex("bind_address: 0\\.0\\.0\\.0"), "bind_address: 127.0.0.1");
  profile = std::regex_replace(profile, std::regex("port: 2368"), "port: " + std::to_string(port));
  ASSERT_NE(profile.find("127.0.0.1"), std::string::npos);
  test::write_text(dir / "lidar.yaml", profile);

  const auto out = dir / "run";
  const std::string scan = test::cli_path().string() + " scan --quiet --profile " + (dir / "lidar.yaml").string() + " --out " +
                           out.string() + " --tunnel " + (test::source_dir() / "config/designs/vlp16-sim-tunnel.yaml").string();
  // The scan binds its port first; the simulator then sends 3 s of packets at the nominal rate (the
  // profile's scan is 10 revolutions, 1 s).
  const std::string sim = std::string(LITHOSCAN_VLP16_SIM) + " --port " + std::to_string(port) + " --seconds 3";
  auto r = test::run("(" + scan + ") & pid=$!; sleep 0.5; " + sim + " >/dev/null; wait $pid");
  ASSERT_EQ(r.exit_code, 0) << r.out << r.err;

  auto cloud = formats::read_ply(out / "scan.ply");
  ASSERT_TRUE(cloud) << cloud.error().message;
  EXPECT_GT(cloud->vertices.size(), 50000u);  // 10 turns of 16 lasers at 0.2 deg, minus the misses

  auto report = nlohmann::json::parse(test::read_text(out / "results/tunnel/report.json"));
  const auto& c = report["counts"];
  const auto& d = report["deviation"];
  // The floor (below the design's open bottom) is dropped; the lining is kept.
  EXPECT_GT(c["model_filter_dropped"]["nearest_the_open_bottom"].get<int>(), 1000);
  EXPECT_GT(c["model_filter_kept"].get<double>(), 0.8 * c["input"].get<double>());
  // On the design within the sensor's resolution: nothing beyond the 5 cm allowable error.
  EXPECT_LT(d["rms_m"].get<double>(), 0.002);
  EXPECT_LT(std::max(-d["min_m"].get<double>(), d["max_m"].get<double>()), 0.01);
  EXPECT_EQ(d["beyond_allowable_over"], 0);
  EXPECT_EQ(d["beyond_allowable_under"], 0);
  for (const char* f : {"deviation.ply", "mesh.ply", "sections.csv", "deviation-map.png"}) {
    EXPECT_TRUE(std::filesystem::exists(out / "results" / "tunnel" / f)) << f;
  }
}
