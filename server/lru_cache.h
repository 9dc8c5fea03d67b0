// A thread-safe LRU cache bounded by bytes, with hit/miss/eviction counters.
#pragma once

#include <cstdint>
#include <cstdio>
#include <functional>
#include <list>
#include <mutex>
#include <string>
#include <unordered_map>
#include <utility>
#include <vector>

namespace isocast::server {

struct CacheCounters {
  std::int64_t hits = 0, misses = 0, evictions = 0, insertions = 0;
  std::int64_t bytes = 0, entries = 0, budget = 0;
};

template <class V>
class LruCache {
 public:
  explicit LruCache(std::int64_t budget_bytes) { counters_.budget = budget_bytes; }

  // The value under key, made most recently used; counts a hit or a miss.
  bool get(const std::string& key, V* out) {
    std::lock_guard lock(mutex_);
    auto it = index_.find(key);
    if (it == index_.end()) {
      ++counters_.misses;
      return false;
    }
    ++counters_.hits;
    order_.splice(order_.begin(), order_, it->second);
    *out = it->second->value;
    return true;
  }

  // Like get, without touching the counters or the order.
  bool peek(const std::string& key, V* out) const {
    std::lock_guard lock(mutex_);
    auto it = index_.find(key);
    if (it == index_.end()) return false;
    *out = it->second->value;
    return true;
  }

  // Inserts (or replaces) key, then evicts least recently used entries until
  // the total fits the budget. An entry larger than the budget is not kept.
  void put(const std::string& key, V value, std::int64_t bytes) {
    std::lock_guard lock(mutex_);
    erase_locked(key);
    if (bytes > counters_.budget) return;
    order_.push_front(Node{key, std::move(value), bytes});
    index_[key] = order_.begin();
    counters_.bytes += bytes;
    ++counters_.insertions;
    while (counters_.bytes > counters_.budget && !order_.empty()) {
      erase_locked(order_.back().key);
      ++counters_.evictions;
    }
    counters_.entries = static_cast<std::int64_t>(order_.size());
  }

  // Removes every entry for which pred(key, value) holds; how many.
  template <class Pred>
  std::int64_t erase_if(Pred pred) {
    std::lock_guard lock(mutex_);
    std::vector<std::string> doomed;
    for (const Node& n : order_)
      if (pred(n.key, n.value)) doomed.push_back(n.key);
    for (const std::string& k : doomed) erase_locked(k);
    return static_cast<std::int64_t>(doomed.size());
  }

  CacheCounters counters() const {
    std::lock_guard lock(mutex_);
    return counters_;
  }

 private:
  struct Node {
    std::string key;
    V value;
    std::int64_t bytes;
  };

  void erase_locked(const std::string& key) {
    auto it = index_.find(key);
    if (it == index_.end()) return;
    counters_.bytes -= it->second->bytes;
    order_.erase(it->second);
    index_.erase(it);
    counters_.entries = static_cast<std::int64_t>(order_.size());
  }

  mutable std::mutex mutex_;
  std::list<Node> order_;  // most recently used first
  std::unordered_map<std::string, typename std::list<Node>::iterator> index_;
  CacheCounters counters_;
};

// FNV-1a, 64 bit: content hashes for cache keys, render ids and ETags.
inline std::uint64_t fnv1a(const void* data, std::size_t size, std::uint64_t h = 1469598103934665603ull) {
  const auto* p = static_cast<const unsigned char*>(data);
  for (std::size_t i = 0; i < size; ++i) h = (h ^ p[i]) * 1099511628211ull;
  return h;
}
inline std::uint64_t fnv1a(const std::string& s) { return fnv1a(s.data(), s.size()); }
inline std::string hex64(std::uint64_t v) {
  char buf[17];
  std::snprintf(buf, sizeof buf, "%016llx", static_cast<unsigned long long>(v));
  return buf;
}

}  // namespace isocast::server
