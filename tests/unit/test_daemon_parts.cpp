// SPDX-License-Identifier: GPL-3.0-or-later
// The daemon's parts without a server: its configuration, the run store (a real SQLite file) and the
// event hub. The processing pipeline it wires up is tested in test_processing_runner.cpp.
#include <fmt/format.h>
#include <gtest/gtest.h>

#include <fstream>
#include <thread>

#include "lithoscan/acquisition/instrument.hpp"
#include "lithoscan/daemon/config.hpp"
#include "lithoscan/daemon/hub.hpp"
#include "lithoscan/daemon/store.hpp"
#include "test_support.hpp"

using namespace lithoscan;
using namespace lithoscan::daemon;

TEST(DaemonConfig, ListenAddressesParseAndOnlyLoopbackGoesWithoutAToken) {
  auto a = parse_listen("127.0.0.1:8470");
  ASSERT_TRUE(a);
  EXPECT_EQ(a->first, "127.0.0.1");
  EXPECT_EQ(a->second, 8470);
  auto b = parse_listen("[::1]:0");
  ASSERT_TRUE(b);
  EXPECT_EQ(b->first, "::1");
  EXPECT_FALSE(parse_listen("127.0.0.1"));
  EXPECT_FALSE(parse_listen("127.0.0.1:99999"));
  EXPECT_FALSE(parse_listen(":80"));
  EXPECT_TRUE(is_loopback("127.3.2.1"));
  EXPECT_TRUE(is_loopback("::1"));
  EXPECT_TRUE(is_loopback("localhost"));
  EXPECT_FALSE(is_loopback("0.0.0.0"));
  EXPECT_FALSE(is_loopback("192.168.1.10"));
  DaemonConfig c;
  c.host = "0.0.0.0";
  auto refused = check_config(c);
  ASSERT_FALSE(refused);
  EXPECT_NE(refused.error().message.find("without a token"), std::string::npos);
  c.token = "t";
  EXPECT_TRUE(check_config(c));
}

TEST(DaemonConfig, TheFileIsReadWithPathsRelativeToItAndUnknownKeysRefused) {
  test::TempDir dir;
  test::write_text(dir / "token", "abc\n");
  test::write_text(dir / "d.yaml", "profile: p.yaml\nstorage: runs\nlisten: 127.0.0.1:0\ntoken_file: token\n"
                                   "limits: {max_body_bytes: 4096}\nengine: {queue_capacity: 4, fsync: false}\n");
  auto c = load_daemon_config(dir / "d.yaml");
  ASSERT_TRUE(c) << c.error().describe();
  EXPECT_EQ(c->profile, (dir / "p.yaml").string());
  EXPECT_EQ(c->storage, dir / "runs");
  EXPECT_EQ(c->port, 0);
  EXPECT_EQ(c->token, "abc");
  EXPECT_EQ(c->max_body_bytes, 4096u);
  EXPECT_EQ(c->engine_queue, 4u);
  EXPECT_FALSE(c->fsync);
  test::write_text(dir / "bad.yaml", "listen: 127.0.0.1:0\nlisen: 1\n");
  auto bad = load_daemon_config(dir / "bad.yaml");
  ASSERT_FALSE(bad);
  EXPECT_NE(bad.error().message.find("lisen"), std::string::npos);
  EXPECT_NE(bad.error().message.find(":2"), std::string::npos) << bad.error().message;  // the line
}

TEST(DaemonConfig, TheProfileRunsSectionGivesRetriesAndStopOnFailure) {
  auto p = parse_config("name: x\nruns: {retry: {attempts: 4, backoff_ms: 50, backoff_factor: 3}, stop_on_failure: true}\n", "p");
  ASSERT_TRUE(p);
  auto policy = acquisition::parse_run_policy(*p);
  ASSERT_TRUE(policy) << policy.error().describe();
  EXPECT_EQ(policy->retry.attempts, 4u);
  EXPECT_EQ(policy->retry.backoff.count(), 50);
  EXPECT_DOUBLE_EQ(policy->retry.backoff_factor, 3.0);
  EXPECT_TRUE(policy->stop_on_failure);
  auto bad = parse_config("runs: {retry: {attempts: 0}}\n", "p");
  EXPECT_FALSE(acquisition::parse_run_policy(*bad));
  auto unknown = parse_config("runs: {retries: 3}\n", "p");
  EXPECT_FALSE(acquisition::parse_run_policy(*unknown));
}

TEST(RunStore, KeepsRunsJournalAndDocumentsAcrossReopening) {
  test::TempDir dir;
  {
    auto store = RunStore::open(dir / "s.db");
    ASSERT_TRUE(store) << store.error().describe();
    RunRecord a;
    a.id = "a";
    a.plan = "{}";
    a.created = "t0";
    a.slices_planned = 3;
    ASSERT_TRUE((*store)->insert_run(a));
    RunRecord b = a;
    b.id = "b";
    ASSERT_TRUE((*store)->insert_run(b));
    EXPECT_EQ(a.order + 1, b.order);
    for (std::uint32_t k = 0; k < 3; ++k) {
      StoredDocument d{k + 1, "event", "{\"slice\":" + std::to_string(k) + "}"};
      ASSERT_TRUE((*store)->record_slice("a", {k, 1.0 * k, "t", false}, d));
    }
    // A replayed slice is journalled once (its document is a new one).
    ASSERT_TRUE((*store)->record_slice("a", {1, 1.0, "t", true}, {4, "event", "{}"}));
    a.state = kDone;
    a.report = {{"counters", {{"x", 1}}}};
    a.slices_planned = 4;  // corrected during the run (a laser scan's sector count, once the scanner says)
    ASSERT_TRUE((*store)->update_run(a));
  }
  auto store = RunStore::open(dir / "s.db");
  ASSERT_TRUE(store);
  auto runs = (*store)->load_runs();
  ASSERT_TRUE(runs);
  ASSERT_EQ(runs->size(), 2u);
  EXPECT_EQ((*runs)[0].id, "a");
  EXPECT_EQ((*runs)[0].state, kDone);
  EXPECT_EQ((*runs)[0].slices_stored, 3u);
  EXPECT_EQ((*runs)[0].slices_planned, 4u);
  EXPECT_EQ((*runs)[1].slices_planned, 3u);
  EXPECT_EQ((*runs)[0].report["counters"]["x"], 1);
  auto journal = (*store)->journal("a");
  ASSERT_TRUE(journal);
  ASSERT_EQ(journal->size(), 3u);
  EXPECT_FALSE((*journal)[1].recovered);
  auto docs = (*store)->documents("a", 2, 10);
  ASSERT_TRUE(docs);
  ASSERT_EQ(docs->size(), 3u);
  EXPECT_EQ(docs->front().seq, 2u);
  EXPECT_EQ(*(*store)->last_seq("a"), 4u);
  EXPECT_EQ(*(*store)->last_seq("b"), 0u);
}

TEST(EventHub, WaitersGetNewDocumentsAndAreSentToTheStoreWhenBehindTheRing) {
  EventHub hub(4);
  hub.prime("r", 0, false);
  std::thread producer([&] {
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
    hub.publish("r", {1, "state", "{}"});
  });
  auto b = hub.wait("r", 1, std::chrono::seconds(5));
  producer.join();
  ASSERT_EQ(b.documents.size(), 1u);
  EXPECT_EQ(b.documents[0]->seq, 1u);
  for (std::uint64_t s = 2; s <= 10; ++s) hub.publish("r", {s, "event", "{}"});
  auto recent = hub.wait("r", 8, std::chrono::milliseconds(10));
  ASSERT_EQ(recent.documents.size(), 3u);
  EXPECT_FALSE(recent.terminal);
  EXPECT_EQ(recent.last_seq, 10u);
  auto old = hub.wait("r", 2, std::chrono::milliseconds(10));
  EXPECT_TRUE(old.behind);  // only the newest 4 are in memory
  // A final run keeps nothing in memory: its streams read the store up to last_seq, then end.
  hub.publish("r", {11, "state", "{}"}, true);
  auto final_doc = hub.wait("r", 11, std::chrono::milliseconds(10));
  EXPECT_TRUE(final_doc.behind);
  EXPECT_TRUE(final_doc.terminal);
  EXPECT_EQ(final_doc.last_seq, 11u);
  auto none = hub.wait("r", 12, std::chrono::milliseconds(10));
  EXPECT_TRUE(none.documents.empty());
  EXPECT_FALSE(none.behind);
  EXPECT_TRUE(none.terminal);
  hub.stop();
  EXPECT_TRUE(hub.wait("r", 11, std::chrono::seconds(5)).stopping);
}

TEST(RunStore, JournalsEachLaserScanSectorOnceAndCountsThemAsStored) {
  test::TempDir dir;
  auto store = RunStore::open(dir / "s.db");
  ASSERT_TRUE(store) << store.error().describe();
  RunRecord r;
  r.id = "scan";
  r.plan = R"({"kind":"laser_scan"})";
  r.created = "t0";
  r.slices_planned = 4;
  ASSERT_TRUE((*store)->insert_run(r));
  for (std::uint32_t k = 0; k < 3; ++k) {
    const SectorRow row{k, k / 2, k % 2, 100 + k, "sectors/s0" + std::to_string(k / 2) + "_k000" + std::to_string(k % 2) + ".ply", "t", false};
    ASSERT_TRUE((*store)->record_sector("scan", row, {k + 1, "event", "{}"}));
  }
  // A sector found again after a crash is journalled once.
  ASSERT_TRUE((*store)->record_sector("scan", {1, 0, 1, 101, "sectors/s00_k0001.ply", "t", true}, {4, "event", "{}"}));
  auto rows = (*store)->sector_journal("scan");
  ASSERT_TRUE(rows);
  ASSERT_EQ(rows->size(), 3u);
  EXPECT_EQ((*rows)[2].station, 1u);
  EXPECT_EQ((*rows)[2].sector, 0u);
  EXPECT_EQ((*rows)[2].points, 102u);
  EXPECT_FALSE((*rows)[1].recovered);
  EXPECT_EQ((*store)->load_runs()->front().slices_stored, 3u);
  EXPECT_TRUE((*store)->journal("scan")->empty());  // the slice journal is the z-stacks'
}

TEST(DaemonConfig, TheProcessingDelayIsReadAndBoundedForRehearsals) {
  test::TempDir dir;
  test::write_text(dir / "d.yaml", "processing: {queue_capacity: 2, queue_timeout_ms: 100, delay_ms: 250}\n");
  auto c = load_daemon_config(dir / "d.yaml");
  ASSERT_TRUE(c) << c.error().describe();
  EXPECT_EQ(c->processing_delay, std::chrono::milliseconds(250));
  EXPECT_EQ(c->processing_queue, 2u);
  test::write_text(dir / "bad.yaml", "processing: {delay_ms: -1}\n");
  auto bad = load_daemon_config(dir / "bad.yaml");
  ASSERT_FALSE(bad);
  EXPECT_NE(bad.error().message.find("delay_ms"), std::string::npos) << bad.error().message;
}

// The durability bound (issue 23): 10 s unless set; 0 or below is refused naming the key and its range
// rather than read as "no bound".
TEST(DaemonConfig, TheDurabilityLatencyBoundHasADefaultAndRefusesZeroAndBelow) {
  test::TempDir dir;
  test::write_text(dir / "none.yaml", "engine: {max_group: 8}\n");
  auto none = load_daemon_config(dir / "none.yaml");
  ASSERT_TRUE(none) << none.error().describe();
  EXPECT_EQ(none->engine_max_durable_latency, std::chrono::milliseconds(10000));
  test::write_text(dir / "set.yaml", "engine: {max_durable_latency_ms: 250}\n");
  auto set = load_daemon_config(dir / "set.yaml");
  ASSERT_TRUE(set) << set.error().describe();
  EXPECT_EQ(set->engine_max_durable_latency, std::chrono::milliseconds(250));
  for (const char* bad : {"0", "-5", "3600001"}) {
    test::write_text(dir / "bad.yaml", fmt::format("engine: {{max_durable_latency_ms: {}}}\n", bad));
    auto refused = load_daemon_config(dir / "bad.yaml");
    ASSERT_FALSE(refused) << bad;
    EXPECT_NE(refused.error().message.find("max_durable_latency_ms"), std::string::npos) << refused.error().message;
    EXPECT_NE(refused.error().message.find("1 to 3600000"), std::string::npos) << refused.error().message;
  }
}
