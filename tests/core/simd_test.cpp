// The run-time SIMD level (core/simd.h): names round-trip, a cap lowers
// the active level and is undone when it ends, and no cap raises it above
// what the CPU runs.
#include "core/simd.h"

#include <gtest/gtest.h>

namespace isocast::simd {
namespace {

TEST(Simd, NamesParseBackAndOthersAreRefused) {
  for (const Level l : {Level::Sse2, Level::Avx2}) EXPECT_EQ(parse(name(l)), l);
  EXPECT_EQ(name(Level::Sse2), "sse2");
  EXPECT_EQ(name(Level::Avx2), "avx2");
  EXPECT_FALSE(parse("AVX2").has_value());
  EXPECT_FALSE(parse("").has_value());
  EXPECT_FALSE(parse("avx512").has_value());
}

TEST(Simd, ACapLowersTheActiveLevelUntilItEnds) {
  const Level before = active();
  EXPECT_LE(before, detected());
  {
    const ScopedCap cap(Level::Sse2);
    EXPECT_EQ(active(), Level::Sse2);
    {
      const ScopedCap up(Level::Avx2);  // a cap above the CPU gives the CPU's level
      EXPECT_LE(active(), detected());
    }
    EXPECT_EQ(active(), Level::Sse2);
  }
  EXPECT_EQ(active(), before);
}

}  // namespace
}  // namespace isocast::simd
