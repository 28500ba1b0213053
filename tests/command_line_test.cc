// The command-line driver over Abseil flags: every accepted form, flag files,
// the errors (which name the flag) and the help text.
#include "engine/util/command_line.h"

#include <string>
#include <vector>

#include "absl/flags/flag.h"
#include "absl/flags/reflection.h"
#include "gtest/gtest.h"
#include "test_util.h"

ABSL_FLAG(int, test_count, 5, "how many things");
ABSL_FLAG(double, test_rate, 1.5, "how fast");
ABSL_FLAG(bool, test_verbose, false, "say more");
ABSL_FLAG(std::string, test_name, "anon", "who");
ABSL_FLAG(std::vector<std::string>, test_list, {}, "some names");

namespace undriven {
namespace {

class CommandLineTest : public ::testing::Test {
 protected:
  absl::StatusOr<ParsedCommandLine> Parse(std::vector<std::string> args) {
    args.insert(args.begin(), "prog");
    argv_.clear();
    for (std::string& a : args) argv_.push_back(a.data());
    return ParseCommandLine(static_cast<int>(argv_.size()), argv_.data());
  }
  absl::FlagSaver saver_;  // every test starts from the defaults
  std::vector<char*> argv_;
  testing_util::TempDir dir_;
};

TEST_F(CommandLineTest, AcceptsEveryForm) {
  absl::StatusOr<ParsedCommandLine> p =
      Parse({"stage", "--test_count=7", "-test_rate", "2.25", "--test_verbose", "--test_name",
             "bob", "--test_list=a,b", "--", "--not_a_flag"});
  ASSERT_TRUE(p.ok()) << p.status();
  EXPECT_EQ(absl::GetFlag(FLAGS_test_count), 7);
  EXPECT_EQ(absl::GetFlag(FLAGS_test_rate), 2.25);
  EXPECT_TRUE(absl::GetFlag(FLAGS_test_verbose));
  EXPECT_EQ(absl::GetFlag(FLAGS_test_name), "bob");
  EXPECT_EQ(absl::GetFlag(FLAGS_test_list), (std::vector<std::string>{"a", "b"}));
  EXPECT_EQ(p->positional, (std::vector<std::string>{"stage", "--not_a_flag"}));
  EXPECT_FALSE(p->help);
  EXPECT_EQ(p->specified.at("test_count"), "7");
  EXPECT_EQ(p->specified.at("test_verbose"), "true");
  EXPECT_EQ(p->specified.count("test_verbose") + p->specified.count("test_missing"), 1u);
}

TEST_F(CommandLineTest, NegatedBooleanAndHelp) {
  ASSERT_TRUE(Parse({"--test_verbose=true", "--notest_verbose"}).ok());
  EXPECT_FALSE(absl::GetFlag(FLAGS_test_verbose));
  absl::StatusOr<ParsedCommandLine> p = Parse({"--help"});
  ASSERT_TRUE(p.ok());
  EXPECT_TRUE(p->help);
  EXPECT_TRUE(Parse({"-h"})->help);
}

TEST_F(CommandLineTest, ErrorsNameTheFlag) {
  absl::StatusOr<ParsedCommandLine> p = Parse({"--test_cuont=3"});
  EXPECT_EQ(p.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(p.status().message().find("unknown flag --test_cuont"), std::string::npos)
      << p.status();
  p = Parse({"--test_count=three"});
  EXPECT_EQ(p.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(p.status().message().find("--test_count=three"), std::string::npos) << p.status();
  p = Parse({"--test_count"});  // a value is needed and none follows
  EXPECT_NE(p.status().message().find("--test_count needs a value"), std::string::npos)
      << p.status();
  p = Parse({"--notest_verbose=1"});
  EXPECT_NE(p.status().message().find("takes no value"), std::string::npos) << p.status();
  p = Parse({"--notest_count"});  // not a boolean: no negated form
  EXPECT_NE(p.status().message().find("unknown flag --notest_count"), std::string::npos)
      << p.status();
  EXPECT_EQ(absl::GetFlag(FLAGS_test_count), 5) << "a failed parse of a value leaves the default";
}

TEST_F(CommandLineTest, FlagFileSuppliesWhatTheCommandLineDoesNot) {
  const std::string f = dir_.File("run.flags");
  testing_util::WriteText(f, "# a comment\n\n--test_count=9\n--test_name=file\n  --test_verbose\n");
  absl::StatusOr<ParsedCommandLine> p = Parse({"--test_name=cli", "--flagfile", f});
  ASSERT_TRUE(p.ok()) << p.status();
  EXPECT_EQ(absl::GetFlag(FLAGS_test_count), 9);
  EXPECT_EQ(absl::GetFlag(FLAGS_test_name), "cli") << "the command line wins, whatever the order";
  EXPECT_TRUE(absl::GetFlag(FLAGS_test_verbose));
  EXPECT_EQ(p->specified.at("test_count"), "9");
}

TEST_F(CommandLineTest, BadFlagFilesNameFileAndLine) {
  const std::string f = dir_.File("bad.flags");
  testing_util::WriteText(f, "--test_count=1\ntest_rate=2\n");
  absl::StatusOr<ParsedCommandLine> p = Parse({"--flagfile=" + f});
  EXPECT_EQ(p.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(p.status().message().find(f + ":2: expected '--name=value'"), std::string::npos)
      << p.status();
  testing_util::WriteText(f, "--test_bogus=1\n");
  p = Parse({"--flagfile=" + f});
  EXPECT_NE(p.status().message().find(f + ":1: unknown flag --test_bogus"), std::string::npos)
      << p.status();
  testing_util::WriteText(f, "--flagfile=other\n");
  EXPECT_NE(Parse({"--flagfile=" + f}).status().message().find("nested --flagfile"),
            std::string::npos);
  p = Parse({"--flagfile=" + dir_.File("missing.flags")});
  EXPECT_EQ(p.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(p.status().message().find("missing.flags"), std::string::npos) << p.status();
}

TEST_F(CommandLineTest, HelpListsEveryFlagWithDefaultAndMeaning) {
  const std::string help = FlagsHelp("prog: does things");
  EXPECT_EQ(help.rfind("prog: does things", 0), 0u);
  EXPECT_NE(help.find("Flags from tests/command_line_test.cc"), std::string::npos) << help;
  EXPECT_NE(help.find("--test_count (default: 5)\n      how many things"), std::string::npos)
      << help;
  EXPECT_NE(help.find("--test_name (default: anon)"), std::string::npos);
  EXPECT_NE(help.find("--test_list (default: none)"), std::string::npos);
  EXPECT_NE(help.find("--flagfile"), std::string::npos);
}

TEST(Choices, NameTheAcceptedValues) {
  EXPECT_EQ(JoinChoices({"a"}), "a");
  EXPECT_EQ(JoinChoices({"a", "b", "c"}), "a, b or c");
  EXPECT_TRUE(CheckChoice("format", "csv", {"csv", "bvh"}).ok());
  absl::Status s = CheckChoice("format", "fbx", {"csv", "bvh"});
  EXPECT_EQ(s.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(s.message(), "--format=fbx: must be csv or bvh");
  EXPECT_EQ(ExitCode("t", absl::OkStatus()), 0);
  EXPECT_EQ(ExitCode("t", absl::InvalidArgumentError("bad")), 2);
  EXPECT_EQ(ExitCode("t", absl::NotFoundError("gone")), 1);
}

}  // namespace
}  // namespace undriven
