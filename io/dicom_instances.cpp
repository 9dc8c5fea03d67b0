#include "io/dicom_instances.h"

#include <algorithm>
#include <cstring>
#include <unordered_map>

#include "io/dicom_tags.h"
#include "io/error.h"
#include "io/file_access.h"
#include "io/load_samples.h"

namespace isocast::dicom {
namespace {

// Byte for byte the same file content (read in 1 MiB blocks).
bool same_bytes(const FileInfo& a, const FileInfo& b) {
  if (a.identity.dev == b.identity.dev && a.identity.ino == b.identity.ino) return true;  // one file, two names
  if (a.identity.size != b.identity.size) return false;
  const InputFile fa = open_input(a.path, a.root), fb = open_input(b.path, b.root);
  if (fa.size() != a.identity.size || fb.size() != b.identity.size) return false;
  constexpr std::size_t kBlock = 1u << 20;
  std::vector<unsigned char> ba(kBlock), bb(kBlock);
  for (std::uint64_t at = 0; at < a.identity.size; at += kBlock) {
    const std::size_t n = static_cast<std::size_t>(std::min<std::uint64_t>(kBlock, a.identity.size - at));
    detail::pread_exactly(fa.fd(), at, ba.data(), n, a.path.string());
    detail::pread_exactly(fb.fd(), at, bb.data(), n, b.path.string());
    if (std::memcmp(ba.data(), bb.data(), n) != 0) return false;
  }
  return true;
}

// Every frame of the file, rescaled (value = stored * slope + intercept).
std::vector<double> values_of(const FileInfo& f) {
  std::vector<std::int64_t> all(static_cast<std::size_t>(f.frames));
  for (std::int64_t k = 0; k < f.frames; ++k) all[static_cast<std::size_t>(k)] = k;
  std::vector<double> out;
  out.reserve(static_cast<std::size_t>(f.frames) * f.rows * f.columns);
  decode_frames(f, all, [&](std::size_t n, std::span<const std::int32_t> v) {
    const FrameInfo& fr = f.frame[n];
    for (std::int32_t s : v) out.push_back(s * fr.slope + fr.intercept);
  });
  return out;
}

// Empty when b is the instance a is; else what differs.
std::string difference(const FileInfo& a, const FileInfo& b) {
  if (same_bytes(a, b)) return {};
  if (a.rows != b.rows || a.columns != b.columns || a.frames != b.frames) return "Rows, Columns or NumberOfFrames";
  for (std::size_t k = 0; k < a.frame.size(); ++k)
    if (a.frame[k].position.has_value() != b.frame[k].position.has_value() ||
        (a.frame[k].position && length(*a.frame[k].position - *b.frame[k].position) > 1e-6))
      return describe_tag(Tag::ImagePositionPatient);
  if (values_of(a) != values_of(b)) return "pixel data";
  return {};
}

}  // namespace

InstanceNotes merge_instances(std::vector<FileInfo>& files) {
  // First file of each SOPInstanceUID; the later ones paired with it.
  std::unordered_map<std::string, std::size_t> first;
  std::vector<std::pair<std::size_t, std::size_t>> repeats;  // (kept, later)
  for (std::size_t i = 0; i < files.size(); ++i) {
    const FileInfo& f = files[i];
    if (!f.problem.empty() || f.sop_instance_uid.empty()) continue;
    const auto [it, fresh] = first.try_emplace(f.sop_instance_uid, i);
    if (!fresh) repeats.emplace_back(it->second, i);
  }
  InstanceNotes notes;
  if (repeats.empty()) return notes;
  std::vector<std::string> differs(repeats.size());
  for (std::size_t r = 0; r < repeats.size(); ++r) differs[r] = difference(files[repeats[r].first], files[repeats[r].second]);
  std::map<std::string, std::pair<std::size_t, std::string>> dropped;  // series -> (count, an example)
  std::vector<bool> drop(files.size(), false);
  for (std::size_t r = 0; r < repeats.size(); ++r) {
    const FileInfo& kept = files[repeats[r].first];
    const FileInfo& later = files[repeats[r].second];
    drop[repeats[r].second] = true;
    if (differs[r].empty()) {
      auto& d = dropped[later.series_uid];
      if (d.first++ == 0) d.second = later.path.string() + " repeats " + kept.path.string();
      continue;
    }
    const std::string problem = describe_tag(Tag::SOPInstanceUID) + " " + kept.sop_instance_uid + " is used by " +
                                kept.path.string() + " and " + later.path.string() + ", which differ in " + differs[r] +
                                " (two different instances under one UID)";
    notes.problems[kept.series_uid].push_back(problem);
    if (later.series_uid != kept.series_uid) notes.problems[later.series_uid].push_back(problem);
  }
  for (const auto& [series, d] : dropped)
    notes.warnings[series].push_back(std::to_string(d.first) + " file(s) repeat instances already read (same " +
                                     describe_tag(Tag::SOPInstanceUID) + " and pixel data) and are left out: " +
                                     d.second + (d.first > 1 ? ", ..." : ""));
  std::size_t w = 0;
  for (std::size_t i = 0; i < files.size(); ++i)
    if (!drop[i]) {
      if (w != i) files[w] = std::move(files[i]);
      ++w;
    }
  files.resize(w);
  return notes;
}

}  // namespace isocast::dicom
