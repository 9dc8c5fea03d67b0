// Shared helpers for the test suite.
#pragma once

#include <gtest/gtest.h>

#include <filesystem>
#include <sstream>
#include <string>

namespace isocast::testing {

// A path under ../shared/data/real (override with $ISOCAST_REAL_DATA).
// Tests that need it start with ISOCAST_REQUIRE_REAL(relative).
std::filesystem::path real_data(const std::string& relative = "");
bool have_real_data();

// True when the environment says CI=true: a prerequisite that is missing
// there fails the test instead of skipping it.
bool in_ci();

// Prints "isocast-skip: Suite.Test: reason" to stderr and returns the
// line. A binary that skipped tests and failed none exits with 77, which
// ctest reports as Skipped, not Passed (a failure still fails it).
std::string announce_skip(const std::string& reason);

// Skips the running test, loudly and with its reason, when `cond` is
// false; under CI=true fails it instead, so a CI run never passes on tests
// that did not run. `reason` is a stream expression. Use in a test body or
// SetUp (it returns from the function).
#define ISOCAST_REQUIRE(cond, reason)                                                      \
  do {                                                                                     \
    if (!(cond)) {                                                                         \
      std::ostringstream isocast_reason_;                                                  \
      isocast_reason_ << reason;                                                           \
      if (::isocast::testing::in_ci())                                                     \
        GTEST_FAIL() << "CI=true and a prerequisite is missing: " << isocast_reason_.str(); \
      GTEST_SKIP() << ::isocast::testing::announce_skip(isocast_reason_.str());            \
    }                                                                                      \
  } while (0)

// The real-data file or folder `relative` must exist (see ISOCAST_REQUIRE).
#define ISOCAST_REQUIRE_REAL(relative)                                         \
  ISOCAST_REQUIRE(std::filesystem::exists(::isocast::testing::real_data(relative)), \
                  "no real data at " << ::isocast::testing::real_data(relative)    \
                                     << " (clone ../shared/data/real or set ISOCAST_REAL_DATA)")

// A fresh, empty scratch folder (under the build tree) of the running
// test: <binary tree>/test-scratch/<Suite.Test>/<name>, so two tests (or
// two test binaries under ctest -j) never share one; removed at the start
// of the next run with the same name.
std::filesystem::path scratch_dir(const std::string& name);

// The built isocast executable (for CLI tests).
std::filesystem::path isocast_exe();

// Runs a shell command, returns its exit status and captures stdout+stderr.
int run(const std::string& command, std::string* output = nullptr);

}  // namespace isocast::testing
