// The process's malloc policy for frames (glibc): freed frame buffers are
// kept for the next frame instead of being returned to the kernel and
// faulted in again. A 512x512 frame's layer buffers are about 7 MB; fresh
// pages cost about 2.3 ms per MB to fault in and clear on the 2-core
// machine measured (docs/bench/README.md), so a frame that gets them fresh
// costs 2 to 10 times one that reuses them. glibc's own adaptive
// threshold reuses them only on some frames (the medians there).
#pragma once

namespace isocast {

// Allocations below 32 MB come from the heap (glibc's default adapts up to
// that bound), and up to 64 MB of freed memory stays at the top of a heap.
// Larger blocks (volumes, range trees) are still mapped and returned on
// free, so a volume budget holds. Leaves the defaults when GLIBC_TUNABLES
// names a malloc tunable (the user chose), and where malloc is not glibc's
// (the sanitizers' allocators). Returns whether it applied the policy.
// Call once, early in main().
bool keep_freed_frame_memory();

}  // namespace isocast
