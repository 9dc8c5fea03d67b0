#include "server/render_queue.h"

#include <algorithm>

namespace isocast::server {

RenderQueue::RenderQueue(int workers, int max_pending) : max_pending_(std::max(1, max_pending)) {
  for (int i = 0; i < std::max(1, workers); ++i) threads_.emplace_back([this] { worker(); });
}

RenderQueue::~RenderQueue() {
  std::deque<Job> dropped;
  {
    std::lock_guard lock(mutex_);
    stop_ = true;
    dropped.swap(pending_);
    counters_.pending = 0;
  }
  cv_.notify_all();
  for (Job& j : dropped) j.cancel();
  for (std::thread& t : threads_) t.join();
}

bool RenderQueue::submit(const std::string& client, std::function<void()> run,
                         std::function<void()> cancel) {
  std::vector<Job> superseded;
  {
    std::lock_guard lock(mutex_);
    // Latest wins: drop this client's jobs that have not started.
    if (!client.empty()) {
      for (auto it = pending_.begin(); it != pending_.end();) {
        if (it->client == client) {
          superseded.push_back(std::move(*it));
          it = pending_.erase(it);
        } else {
          ++it;
        }
      }
    }
    counters_.superseded += static_cast<std::int64_t>(superseded.size());
    const bool full = stop_ || static_cast<int>(pending_.size()) >= max_pending_;
    if (full) {
      ++counters_.rejected;
    } else {
      pending_.push_back(Job{client, std::move(run), std::move(cancel)});
    }
    counters_.pending = static_cast<std::int64_t>(pending_.size());
    if (full) {
      for (Job& j : superseded) j.cancel();
      return false;
    }
  }
  cv_.notify_one();
  for (Job& j : superseded) j.cancel();
  return true;
}

QueueCounters RenderQueue::counters() const {
  std::lock_guard lock(mutex_);
  return counters_;
}

void RenderQueue::worker() {
  for (;;) {
    Job job;
    {
      std::unique_lock lock(mutex_);
      cv_.wait(lock, [this] { return stop_ || !pending_.empty(); });
      if (pending_.empty()) return;  // stopping
      job = std::move(pending_.front());
      pending_.pop_front();
      counters_.pending = static_cast<std::int64_t>(pending_.size());
      ++counters_.running;
    }
    try {
      job.run();
    } catch (...) {
      // Jobs report their own failures; a stray exception must not end the worker.
    }
    std::lock_guard lock(mutex_);
    --counters_.running;
    ++counters_.completed;
  }
}

}  // namespace isocast::server
