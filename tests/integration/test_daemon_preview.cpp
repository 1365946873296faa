// SPDX-License-Identifier: GPL-3.0-or-later
// The growing model through lithoscand (issue 18): a z-stack with reconstruct announces preview
// generations in its event stream while the slices arrive, and GET /api/v1/runs/ID/preview serves the
// newest (ETag: its generation, 304 when unchanged, 404 before the first or without reconstruct).
#include "daemon_support.hpp"
#include "lithoscan/formats/mesh_preview.hpp"

using namespace lithoscan;
using nlohmann::json;

TEST(DaemonPreview, AZStackWithReconstructPublishesGrowingPreviewsThatTheApiServes) {
  test::DaemonFixture f;
  ASSERT_TRUE(f.daemon.start()) << f.daemon.log();
  auto c = f.daemon.client();
  auto other = f.daemon.client();  // the stream holds `c`
  constexpr int kSlices = 40;
  const json steps = json::array({json{{"reconstruct", {{"preview_every", 4}, {"preview_every_s", 0}, {"preview_max_triangles", 20000}}}}});
  json answer;
  auto plan = test::plan_json(kSlices, 128, {"fluorescence"}, {"reconstruct"}, 0.1);  // about 30 ms a slice
  plan["processing"] = steps;
  const std::string id = test::submit(c, plan, &answer);
  ASSERT_FALSE(id.empty()) << answer;

  struct Seen {
    json notice;
    formats::MeshPreviewHeader header;
    std::string etag;
    std::uint32_t slices_stored = 0;
  };
  std::vector<Seen> seen;
  std::uint32_t stored = 0;
  auto events = test::read_stream(c, id, 0, [&](const test::Sse& e) {
    if (e.event == "event") stored = std::max<std::uint32_t>(stored, e.data["doc"]["data"].value("slice", 0u) + 1);
    if (e.event != "preview") return false;
    auto res = other.Get(("/api/v1/runs/" + id + "/preview").c_str());
    EXPECT_TRUE(res);
    if (!res) return true;
    EXPECT_EQ(res->status, 200) << res->body;
    auto h = formats::decode_mesh_preview(res->body, "GET /preview");
    EXPECT_TRUE(h) << (h ? "" : h.error().message);
    if (!h) return true;
    seen.push_back({e.data["doc"], h->header, res->get_header_value("ETag"), stored});
    return false;
  });
  auto run = test::get_json(c, "/api/v1/runs/" + id);
  ASSERT_EQ(run["state"], "done") << run << f.daemon.log();
  ASSERT_GE(seen.size(), 3u) << "two live generations and the final one";
  std::size_t live = 0;
  for (std::size_t i = 0; i < seen.size(); ++i) {
    const auto& s = seen[i];
    // The file served is the one announced or a newer one (the step may have written the next meanwhile).
    EXPECT_GE(s.header.generation, s.notice["generation"].get<std::uint64_t>());
    EXPECT_EQ(s.etag, "\"preview-" + std::to_string(s.header.generation) + "\"");
    EXPECT_LE(s.header.triangles, 20000u);
    EXPECT_GT(s.header.triangles, 0u);
    EXPECT_EQ(s.header.slices_planned, static_cast<std::uint32_t>(kSlices));
    if (i > 0) {
      EXPECT_GT(s.notice["generation"].get<std::uint64_t>(), seen[i - 1].notice["generation"].get<std::uint64_t>());
    }
    const bool final = s.notice["final"].get<bool>();
    EXPECT_EQ(final, i + 1 == seen.size());
    if (!final) {
      ++live;
      EXPECT_LE(s.notice["slices"].get<int>(), kSlices);
      if (i > 0) {
        EXPECT_GT(s.notice["slices"].get<int>(), seen[i - 1].notice["slices"].get<int>());
      }
    }
  }
  EXPECT_GE(live, 2u);
  EXPECT_LT(seen.front().slices_stored, static_cast<std::uint32_t>(kSlices)) << "the first preview came during the z-stack";
  EXPECT_TRUE(seen.back().header.flags & formats::kMeshPreviewFinal);

  // Unchanged: 304 against its ETag; the step's report has the previews' costs.
  httplib::Headers same{{"If-None-Match", seen.back().etag}};
  auto again = other.Get(("/api/v1/runs/" + id + "/preview").c_str(), same);
  ASSERT_TRUE(again);
  EXPECT_EQ(again->status, 304);
  auto report = test::get_json(c, "/api/v1/runs/" + id + "/files/results/reconstruct/report.json");
  EXPECT_EQ(report["live_preview"]["generations"].get<std::size_t>(), seen.size()) << report["live_preview"];

  // No preview: a run without reconstruct, and a run that does not exist.
  const std::string plain = test::submit(c, test::plan_json(2, 32, {"fluorescence"}));
  ASSERT_FALSE(plain.empty());
  test::read_stream(c, plain);
  int status = 0;
  auto none = test::get_json(c, "/api/v1/runs/" + plain + "/preview", &status);
  EXPECT_EQ(status, 404);
  EXPECT_NE(none.dump().find("no preview yet"), std::string::npos) << none;
  test::get_json(c, "/api/v1/runs/nosuchrun/preview", &status);
  EXPECT_EQ(status, 404);
}
