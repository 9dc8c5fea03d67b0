// Linked into every test binary and the `isocast` binary of the
// ThreadSanitizer build only (tests/CMakeLists.txt, cli/CMakeLists.txt,
// ISOCAST_TSAN). Debian's oneTBB is not built with
// -fsanitize=thread, so TSan sees none of the happens-before edges of its
// scheduler: every parallel_for body raced with its caller in TSan's eyes,
// and scripts/tsan.supp dropped those reports (about 20 000 per
// composite test, each matched against the suppressions at a cost that
// made test_scenes take 3 to 4 minutes for what release runs in 0.5 s).
// With oneTBB held to one thread, a loop body runs on the thread that
// called it, so TSan checks what it can check: the threads the project
// starts itself (render queue, HTTP pool, volume loader, drain) against
// each other, including the TBB loop bodies they run. The thread-count
// invariance of the parallel code is tested by the release and ASan suites.
#include <tbb/global_control.h>

namespace {
const tbb::global_control serial_tbb(tbb::global_control::max_allowed_parallelism, 1);
}  // namespace
