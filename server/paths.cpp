#include "server/paths.h"

#include <system_error>

namespace isocast::server {

PathCheck confine(const std::filesystem::path& root, const std::string& relative,
                  std::filesystem::path* resolved) {
  namespace fs = std::filesystem;
  if (relative.empty() || relative.find('\0') != std::string::npos) return PathCheck::Invalid;
  const fs::path rel(relative);
  if (rel.is_absolute() || rel.has_root_name()) return PathCheck::Invalid;
  std::error_code ec;
  fs::path base = fs::weakly_canonical(root, ec);
  if (ec) return PathCheck::Missing;
  if (base.filename().empty()) base = base.parent_path();  // "dir/" -> "dir"
  // Resolve symlinks and "..", then require base to be a prefix, element by element.
  const fs::path full = fs::weakly_canonical(base / rel, ec);
  if (ec) return PathCheck::Invalid;
  auto b = base.begin(), f = full.begin();
  for (; b != base.end(); ++b, ++f)
    if (f == full.end() || *b != *f) return PathCheck::Outside;
  if (!fs::exists(full, ec)) return PathCheck::Missing;
  *resolved = full;
  return PathCheck::Ok;
}

}  // namespace isocast::server
