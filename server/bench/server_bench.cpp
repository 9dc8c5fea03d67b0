// Load benchmark of the rendering service over loopback: requests/s and
// latency percentiles for uncached renders, cached renders and composites,
// with a few concurrent clients.
//   server_bench [--clients C] [--requests N] [--size S] [--volume ID]
//   server_bench --frames 1 [--size 512] [--volume ID]: one client, the
//     interactive frame's server time: X-Composite-Ms (median of 20 colour
//     and light changes in a row) as PNG and as JPEG (Accept), against fresh
//     renders of the same scene size in the same run (X-Render-Ms and the
//     answer's wall time, median of 5).
#include <httplib.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <nlohmann/json.hpp>
#include <string>
#include <thread>
#include <vector>

#include "server/server.h"

namespace {

using nlohmann::json;
using Clock = std::chrono::steady_clock;

struct Args {
  int clients = 4, requests = 40, size = 256, frames = 0;
  std::string volume = "head";
};

Args parse(int argc, char** argv) {
  Args a;
  for (int i = 1; i + 1 < argc; i += 2) {
    const std::string k = argv[i];
    if (k == "--clients") a.clients = std::max(1, std::atoi(argv[i + 1]));
    else if (k == "--requests") a.requests = std::max(1, std::atoi(argv[i + 1]));
    else if (k == "--size") a.size = std::clamp(std::atoi(argv[i + 1]), 8, 4096);
    else if (k == "--volume") a.volume = argv[i + 1];
    else if (k == "--frames") a.frames = std::atoi(argv[i + 1]);
  }
  return a;
}

// A view of the volume turned by `angle` about the vertical axis.
json scene(const Args& a, double angle) {
  return {{"volume", a.volume}, {"width", a.size}, {"height", a.size},
          {"camera", {{"position", {-400 * std::sin(angle), -400 * std::cos(angle), 0}},
                      {"look_at", {0, 0, 0}}, {"up", {0, 0, 1}}, {"height_mm", 240}}}};
}

double percentile(std::vector<double> v, double p) {
  std::sort(v.begin(), v.end());
  return v[std::min(v.size() - 1, static_cast<std::size_t>(p * (v.size() - 1) + 0.5))];
}

// Runs `requests` calls of make(i) -> (path, body) over `clients` threads.
void run(const char* name, const Args& a, int port,
         const std::function<std::pair<std::string, std::string>(int)>& make) {
  std::atomic<int> next{0}, failures{0};
  std::vector<std::vector<double>> lat(a.clients);
  const auto t0 = Clock::now();
  std::vector<std::thread> threads;
  for (int c = 0; c < a.clients; ++c)
    threads.emplace_back([&, c] {
      httplib::Client cli("127.0.0.1", port);
      cli.set_read_timeout(300, 0);
      for (int i; (i = next++) < a.requests;) {
        const auto [path, body] = make(i);
        const auto s = Clock::now();
        auto r = cli.Post(path.c_str(), body, "application/json");
        lat[c].push_back(std::chrono::duration<double, std::milli>(Clock::now() - s).count());
        if (!r || r->status != 200) ++failures;
      }
    });
  for (auto& t : threads) t.join();
  const double secs = std::chrono::duration<double>(Clock::now() - t0).count();
  std::vector<double> all;
  for (auto& l : lat) all.insert(all.end(), l.begin(), l.end());
  std::printf("%-16s %4d req  %2d clients  %8.1f req/s  p50 %7.1f ms  p90 %7.1f ms  p99 %7.1f ms  failed %d\n",
              name, a.requests, a.clients, a.requests / secs, percentile(all, 0.5), percentile(all, 0.9),
              percentile(all, 0.99), failures.load());
}

double median(std::vector<double> v) { return percentile(std::move(v), 0.5); }

double wall_ms(Clock::time_point t0) { return std::chrono::duration<double, std::milli>(Clock::now() - t0).count(); }

// --frames: see the header.
int frames(const Args& a, httplib::Client& cli) {
  std::vector<double> render_ms, render_wall;
  std::string id;
  for (int i = 0; i < 5; ++i) {
    json body = scene(a, 0.37 * (i + 1));
    body["quality"] = "interactive";
    const auto t0 = Clock::now();
    auto r = cli.Post("/v1/renders", {{"Accept", "image/jpeg"}}, body.dump(), "application/json");
    if (!r || r->status != 200) { std::fprintf(stderr, "render failed\n"); return 1; }
    render_wall.push_back(wall_ms(t0));
    render_ms.push_back(std::stod(r->get_header_value("X-Render-Ms")));
    id = r->get_header_value("X-Render-Id");
  }
  std::printf("fresh render   (interactive, %dx%d asked): X-Render-Ms median %7.2f, answer %7.2f ms (median of 5)\n",
              a.size, a.size, median(render_ms), median(render_wall));
  for (const char* accept : {"image/png", "image/jpeg"}) {
    std::vector<double> ms, wall;
    std::size_t bytes = 0;
    for (int i = 0; i < 20; ++i) {
      const double c = (i % 16) / 15.0;
      json body{{"quality", "interactive"},
                {"tissues", {{{"color", {c, 0.5, 1 - c}}}}},
                {"light", {{"type", "directional"}, {"direction", {std::cos(i * 0.3), std::sin(i * 0.3), -1}}}}};
      const auto t0 = Clock::now();
      auto r = cli.Post(("/v1/renders/" + id + "/composite").c_str(), {{"Accept", accept}}, body.dump(),
                        "application/json");
      if (!r || r->status != 200) { std::fprintf(stderr, "composite failed\n"); return 1; }
      wall.push_back(wall_ms(t0));
      ms.push_back(std::stod(r->get_header_value("X-Composite-Ms")));
      bytes = r->body.size();
    }
    std::printf("composite %-10s X-Composite-Ms median %7.2f, answer %7.2f ms (median of 20), %zu bytes; "
                "fresh render answer / X-Composite-Ms = %.1fx\n",
                accept, median(ms), median(wall), bytes, median(render_wall) / median(ms));
  }
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  const Args a = parse(argc, argv);
  isocast::server::ServerConfig config;
  config.port = 0;
  config.max_queue = 4 * a.clients;
  isocast::server::Server server(config);
  server.start();
  const int port = server.port();
  httplib::Client cli("127.0.0.1", port);
  // Load the volume (bounded wait).
  for (int i = 0; i < 1200; ++i) {
    auto r = cli.Get(("/v1/volumes/" + a.volume).c_str());
    if (!r || r->status != 200) { std::fprintf(stderr, "no volume %s\n", a.volume.c_str()); return 1; }
    const std::string st = json::parse(r->body)["status"];
    if (st == "ready") break;
    if (st == "failed") { std::fprintf(stderr, "%s failed to load\n", a.volume.c_str()); return 1; }
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
  }
  std::printf("server_bench: volume %s, %dx%d, loopback port %d\n", a.volume.c_str(), a.size, a.size, port);
  if (a.frames) return frames(a, cli);
  run("render uncached", a, port, [&](int i) {
    return std::make_pair(std::string("/v1/renders"), scene(a, 0.05 * (i + 1)).dump());
  });
  run("render cached", a, port, [&](int i) {
    return std::make_pair(std::string("/v1/renders"), scene(a, 0.05 * (i % 4 + 1)).dump());
  });
  auto r = cli.Post("/v1/renders", scene(a, 0).dump(), "application/json");
  const std::string id = r ? r->get_header_value("X-Render-Id") : "";
  run("composite", a, port, [&](int i) {
    const double c = (i % 16) / 15.0;
    json body{{"tissues", {{{"color", {c, 0.5, 1 - c}}}}},
              {"light", {{"type", "directional"}, {"direction", {std::cos(i * 0.3), std::sin(i * 0.3), -1}}}}};
    return std::make_pair("/v1/renders/" + id + "/composite", body.dump());
  });
  auto m = cli.Get("/v1/metrics");
  if (m) std::printf("metrics: %s\n", m->body.c_str());
  return 0;
}
