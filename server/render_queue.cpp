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

std::uint64_t RenderQueue::submit(const std::string& client, std::function<void()> run,
                                  std::function<void()> cancel) {
  std::vector<Job> superseded;
  std::uint64_t ticket = 0;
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
      ticket = next_ticket_++;
      pending_.push_back(Job{ticket, client, std::move(run), std::move(cancel)});
    }
    counters_.pending = static_cast<std::int64_t>(pending_.size());
    if (full) {
      for (Job& j : superseded) j.cancel();
      return 0;
    }
  }
  cv_.notify_one();
  for (Job& j : superseded) j.cancel();
  return ticket;
}

bool RenderQueue::cancel(std::uint64_t ticket) {
  Job dropped;
  {
    std::lock_guard lock(mutex_);
    const auto it = std::find_if(pending_.begin(), pending_.end(), [&](const Job& j) { return j.ticket == ticket; });
    if (it == pending_.end()) return false;
    dropped = std::move(*it);
    pending_.erase(it);
    counters_.pending = static_cast<std::int64_t>(pending_.size());
    ++counters_.cancelled;
  }
  dropped.cancel();
  return true;
}

int RenderQueue::cancel_all() {
  std::deque<Job> dropped;
  {
    std::lock_guard lock(mutex_);
    dropped.swap(pending_);
    counters_.pending = 0;
    counters_.cancelled += static_cast<std::int64_t>(dropped.size());
  }
  for (Job& j : dropped) j.cancel();
  return static_cast<int>(dropped.size());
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
