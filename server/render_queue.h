// The render worker pool: jobs run on their own threads, never on the HTTP
// threads. The queue of pending jobs is bounded (past it submit refuses),
// and a client's newer job supersedes its older pending one (latest wins),
// so dragging never queues stale frames.
#pragma once

#include <condition_variable>
#include <cstdint>
#include <deque>
#include <functional>
#include <mutex>
#include <string>
#include <thread>
#include <vector>

namespace isocast::server {

struct QueueCounters {
  std::int64_t pending = 0, running = 0, completed = 0, superseded = 0, rejected = 0;
  std::int64_t cancelled = 0;  // dropped before they ran (client gone, shutdown)
};

class RenderQueue {
 public:
  RenderQueue(int workers, int max_pending);
  ~RenderQueue();  // cancels pending jobs, finishes running ones
  RenderQueue(const RenderQueue&) = delete;
  RenderQueue& operator=(const RenderQueue&) = delete;

  // Queues `run`. A pending job with the same non-empty client key is
  // dropped first and its `cancel` called. Returns the job's ticket (> 0),
  // or 0 (and calls nothing) when max_pending jobs are already waiting.
  std::uint64_t submit(const std::string& client, std::function<void()> run, std::function<void()> cancel);
  // Drops the job if it has not started yet and calls its `cancel`; true
  // then. A running or finished job is left alone (false).
  bool cancel(std::uint64_t ticket);
  // Drops every pending job (calling each `cancel`); running ones finish.
  // Returns how many were dropped.
  int cancel_all();
  QueueCounters counters() const;

 private:
  struct Job {
    std::uint64_t ticket = 0;
    std::string client;
    std::function<void()> run, cancel;
  };
  void worker();

  mutable std::mutex mutex_;
  std::condition_variable cv_;
  std::deque<Job> pending_;
  QueueCounters counters_;
  int max_pending_;
  std::uint64_t next_ticket_ = 1;
  bool stop_ = false;
  std::vector<std::thread> threads_;
};

}  // namespace isocast::server
