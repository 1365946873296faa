// SPDX-License-Identifier: GPL-3.0-or-later
#include <gtest/gtest.h>

#include "lithoscan/core/config.hpp"
#include "lithoscan/core/text.hpp"
#include "test_support.hpp"

using namespace lithoscan;

TEST(Config, ReadsTypedValuesAndDefaults) {
  auto doc = parse_config("a: 3\nb: 2.5\nc: yes\nd: [x, y]\n", "t.yaml");
  ASSERT_TRUE(doc);
  EXPECT_EQ(*doc->get<int>("a"), 3);
  EXPECT_DOUBLE_EQ(*doc->get<double>("b"), 2.5);
  EXPECT_TRUE(*doc->get<bool>("c"));
  EXPECT_EQ(doc->child("d")->as_list<std::string>()->size(), 2u);
  EXPECT_EQ(*doc->get_or<int>("missing", 7), 7);
}

TEST(Config, TypeErrorNamesFileLineAndKey) {
  auto doc = parse_config("zstack:\n  start_um: 0\n  step_um: fast\n", "plan.yaml");
  ASSERT_TRUE(doc);
  auto v = doc->child("zstack")->get<double>("step_um");
  ASSERT_FALSE(v);
  EXPECT_EQ(v.error().code, Errc::parse_error);
  EXPECT_NE(v.error().message.find("plan.yaml:3"), std::string::npos) << v.error().message;
  EXPECT_NE(v.error().message.find("zstack.step_um"), std::string::npos) << v.error().message;
  EXPECT_NE(v.error().message.find("fast"), std::string::npos) << v.error().message;
}

TEST(Config, MissingKeyNamesTheParentLine) {
  auto doc = parse_config("top: 1\nzstack:\n  start_um: 0\n", "plan.yaml");
  auto v = doc->child("zstack")->get<double>("step_um");
  ASSERT_FALSE(v);
  EXPECT_NE(v.error().message.find("plan.yaml:3"), std::string::npos) << v.error().message;
  EXPECT_NE(v.error().message.find("missing key 'step_um'"), std::string::npos) << v.error().message;
}

TEST(Config, UnknownKeyIsRefusedWithTheKnownOnes) {
  auto doc = parse_config("a: 1\nbee: 2\n", "p.yaml");
  auto r = doc->check_keys({"a", "b"});
  ASSERT_FALSE(r);
  EXPECT_NE(r.error().message.find("p.yaml:2: bee: unknown key (known keys: a, b)"), std::string::npos) << r.error().message;
}

TEST(Config, SyntaxErrorNamesLineAndColumn) {
  auto doc = parse_config("a: [1, 2\nb: 3\n", "bad.yaml");
  ASSERT_FALSE(doc);
  EXPECT_EQ(doc.error().code, Errc::parse_error);
  EXPECT_NE(doc.error().message.find("bad.yaml:"), std::string::npos);
}

TEST(Config, NonFiniteNumbersAreRefused) {
  auto doc = parse_config("x: .nan\n", "n.yaml");
  EXPECT_FALSE(doc->get<double>("x"));
}

TEST(Config, MissingFileIsNotFound) {
  auto doc = load_config_file("/nonexistent/lithoscan.yaml");
  ASSERT_FALSE(doc);
  EXPECT_EQ(doc.error().code, Errc::not_found);
}

TEST(Errors, CodesMapToExitAndHttpStatus) {
  EXPECT_EQ(exit_code(Errc::invalid_argument), 2);
  EXPECT_EQ(exit_code(Errc::parse_error), 2);
  EXPECT_EQ(exit_code(Errc::timeout), 1);
  EXPECT_EQ(http_status(Errc::invalid_argument), 400);
  EXPECT_EQ(http_status(Errc::busy), 409);
  EXPECT_EQ(errc_name(Errc::disconnected), "disconnected");
}

TEST(Text, FirstInvalidUtf8FindsTheFirstByteThatIsNotWellFormed) {
  using lithoscan::first_invalid_utf8;
  EXPECT_FALSE(first_invalid_utf8("plain ascii"));
  EXPECT_FALSE(first_invalid_utf8("Gneis \xC3\xA4 \xE2\x82\xAC \xF0\x9F\xAA\xA8"));  // 2-, 3- and 4-byte forms
  EXPECT_EQ(first_invalid_utf8("ab\xFF"), 2u);
  EXPECT_EQ(first_invalid_utf8("\xC0\xAF"), 0u);          // overlong '/'
  EXPECT_EQ(first_invalid_utf8("x\xE0\x80\xAF"), 1u);     // overlong 3-byte
  EXPECT_EQ(first_invalid_utf8("\xED\xA0\x80"), 0u);      // a surrogate
  EXPECT_EQ(first_invalid_utf8("\xF4\x90\x80\x80"), 0u);  // above U+10FFFF
  EXPECT_EQ(first_invalid_utf8("ok\xE2\x82"), 2u);        // cut short
  EXPECT_EQ(first_invalid_utf8("\xC3\x28"), 0u);          // a continuation byte missing
}

TEST(Text, APlanThatIsNotUtf8IsRefusedWithItsLineAndColumn) {
  auto r = lithoscan::parse_config("kind: zstack\nname: \"ab\xFE\"\n", "plan.yaml");
  ASSERT_FALSE(r);
  EXPECT_NE(r.error().message.find("plan.yaml:2:10: not UTF-8 (byte 0xFE"), std::string::npos) << r.error().message;
}
