// `isocast serve --port 0` as a child process: SIGTERM while a slow render
// runs drains it (the request still gets its PNG), refuses new connections
// and exits 0 within a bound; and the process writes nothing into its data
// folder, its working folder or its temporary folder.
#include <gtest/gtest.h>
#include <signal.h>
#include <sys/stat.h>
#include <sys/wait.h>

#include <atomic>
#include <chrono>
#include <fstream>
#include <optional>
#include <regex>
#include <thread>

#include "io/load.h"
#include "samples/dicom_writer.h"
#include "samples/phantoms.h"
#include "tests/common/testing.h"
#include "tests/server_faults/fault_util.h"

namespace isocast::faults {
namespace {

// The port from "isocast serve: viewer at http://127.0.0.1:PORT/".
int port_of(const std::string& line) {
  static const std::regex url(R"(http://127\.0\.0\.1:([0-9]+)/)");
  std::smatch m;
  return std::regex_search(line, m, url) ? std::stoi(m[1]) : -1;
}

TEST(ServeProcess, SigtermDrainsTheRunningRenderRefusesNewConnectionsAndExitsZero) {
  const fs::path root = testing::scratch_dir("server_faults_sigterm");
  const fs::path data = root / "data", cwd = root / "cwd", tmp = root / "tmp";
  for (const fs::path& d : {data / "ct", cwd, tmp}) fs::create_directories(d);
  const Volume cone = make_phantom("cone");
  save_volume(cone, data / "cone.nii");
  write_dicom_series(cone, data / "ct");
  // A drain long enough for the slow render even under the sanitizers.
  std::ofstream(root / "serve.json") << R"({"render_threads": 1, "render_workers": 1, "drain_timeout_s": 600})";
  const Snapshot data_before = snapshot(data);

  Child serve(testing::isocast_exe(),
              {"serve", "--port", "0", "--data", data.string(), "--config", (root / "serve.json").string()},
              cwd, {"TMPDIR=" + tmp.string()});
  std::string line;
  ASSERT_TRUE(serve.read_line(&line, 60)) << "isocast serve printed nothing";
  const int port = port_of(line);
  ASSERT_GT(port, 0) << line;
  auto client = make_client(port);

  // Load from the data folder (a NIfTI file and a DICOM series) and render both.
  for (const char* path : {"cone.nii", "ct"}) {
    auto r = post_json(*client, "/v1/volumes", {{"path", path}});
    ASSERT_TRUE(r);
    const std::string id = json::parse(r->body, nullptr, false).value("id", "");
    const json v = wait_loaded(port, id, 120);
    ASSERT_EQ(v.value("status", ""), "ready") << v.dump();
    auto img = post_json(*client, "/v1/renders", {{"volume", id}, {"width", 32}, {"height", 32}});
    ASSERT_TRUE(img);
    EXPECT_EQ(img->status, 200) << img->body;
  }
  ASSERT_EQ(wait_loaded(port, "head", 120).value("status", ""), "ready");

  // A slow still render, then SIGTERM while it runs.
  std::optional<httplib::Result> slow_answer;
  std::atomic<bool> answered{false};
  std::jthread t([&] {
    slow_answer.emplace(post_json(*make_client(port, 600), "/v1/renders", {{"volume", "head"}, {"width", 640}, {"height", 640}}));
    answered = true;
  });
  ASSERT_TRUE(wait_until([&] { return counter(metrics(port), "queue", "running") == 1; }, 60));
  // An open keep-alive connection, idle when the signal comes.
  client->set_keep_alive(true);
  ASSERT_TRUE(client->Get("/v1/volumes"));
  serve.signal(SIGTERM);
  // New connections are refused while the render still runs.
  const bool refused = wait_until([&] { return connection_refused(port); }, 30);
  const bool refused_before_answer = refused && !answered;
  // A new request on the open connection is refused too (503), while draining.
  auto late = client->Get("/v1/volumes");
  const bool late_before_answer = !answered;
  t.join();
  EXPECT_TRUE(refused) << "still accepting connections after SIGTERM";
  EXPECT_TRUE(refused_before_answer) << "the listener closed only after the render was answered";
  const httplib::Result& slow = *slow_answer;
  ASSERT_TRUE(late_before_answer) << "the slow render finished too early to test the drain";
  ASSERT_TRUE(late) << httplib::to_string(late.error());
  EXPECT_EQ(late->status, 503);
  EXPECT_EQ(late->get_header_value("Connection"), "close");
  ASSERT_TRUE(slow) << "the in-flight request got no answer: " << httplib::to_string(slow.error());
  EXPECT_EQ(slow->status, 200) << slow->body;
  EXPECT_EQ(png_size(slow->body), std::make_pair(640, 640));
  // Exits 0 within a bound once drained.
  int status = 0;
  ASSERT_TRUE(serve.wait_exit(30, &status)) << "isocast serve did not exit within 30 s of the drain";
  EXPECT_TRUE(WIFEXITED(status)) << "killed by signal " << (WIFSIGNALED(status) ? WTERMSIG(status) : 0);
  EXPECT_EQ(WIFEXITED(status) ? WEXITSTATUS(status) : -1, 0);
  // It said how many requests it drained: the slow render.
  std::string said;
  while (serve.read_line(&line, 5)) said += line + "\n";
  EXPECT_NE(said.find("stopped (1 request"), std::string::npos) << said;

  // Nothing written into the data folder, the working folder or TMPDIR.
  EXPECT_EQ(snapshot(data), data_before);
  EXPECT_TRUE(fs::is_empty(cwd));
  EXPECT_TRUE(fs::is_empty(tmp));
}

// A FIFO in the data folder: its load fails at once naming it, a load
// posted after it succeeds, and SIGTERM ends the process promptly. (It used
// to block the one loader thread in open() for good, queue every later load
// behind it and keep the process from exiting after "stopped".)
TEST(ServeProcess, FifoInTheDataFolderBlocksNeitherLoadingNorTheExit) {
  const fs::path root = testing::scratch_dir("server_faults_sigterm_fifo");
  const fs::path data = root / "data";
  fs::create_directories(data);
  save_volume(make_phantom("cone"), data / "cone.nii");
  ASSERT_EQ(::mkfifo((data / "fifo.nii").c_str(), 0600), 0);
  Child serve(testing::isocast_exe(), {"serve", "--port", "0", "--data", data.string()}, root);
  std::string line;
  ASSERT_TRUE(serve.read_line(&line, 60)) << "isocast serve printed nothing";
  const int port = port_of(line);
  ASSERT_GT(port, 0) << line;
  auto client = make_client(port);
  auto id_of = [&](const char* path) {
    auto r = post_json(*client, "/v1/volumes", {{"path", path}});
    return r ? json::parse(r->body, nullptr, false).value("id", "") : "";
  };
  const json fifo = wait_loaded(port, id_of("fifo.nii"), 10);
  EXPECT_EQ(fifo.value("status", ""), "failed") << "the FIFO load did not end: " << fifo.dump();
  EXPECT_NE(fifo.value("error", "").find("fifo.nii: is a FIFO"), std::string::npos) << fifo.dump();
  const json cone = wait_loaded(port, id_of("cone.nii"), 20);
  EXPECT_EQ(cone.value("status", ""), "ready") << "a later load never ran: " << cone.dump().substr(0, 200);
  serve.signal(SIGTERM);
  const auto t0 = std::chrono::steady_clock::now();
  int status = 0;
  ASSERT_TRUE(serve.wait_exit(10, &status)) << "isocast serve did not exit within 10 s of SIGTERM";
  std::printf("[ fifo ] exited %.2f s after SIGTERM\n",
              std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
  EXPECT_TRUE(WIFEXITED(status) && WEXITSTATUS(status) == 0) << status;
}

// SIGINT (Ctrl-C) stops an idle server the same way: exit status 0.
TEST(ServeProcess, SigintStopsAnIdleServerWithStatusZero) {
  const fs::path cwd = testing::scratch_dir("server_faults_sigint");
  Child serve(testing::isocast_exe(), {"serve", "--port", "0"}, cwd);
  std::string line;
  ASSERT_TRUE(serve.read_line(&line, 60));
  const int port = port_of(line);
  ASSERT_GT(port, 0) << line;
  auto r = make_client(port)->Get("/v1/volumes");
  ASSERT_TRUE(r);
  EXPECT_EQ(r->status, 200);
  serve.signal(SIGINT);
  int status = 0;
  ASSERT_TRUE(serve.wait_exit(30, &status));
  EXPECT_TRUE(WIFEXITED(status) && WEXITSTATUS(status) == 0) << status;
  EXPECT_TRUE(connection_refused(port));
  EXPECT_TRUE(fs::is_empty(cwd));
}

}  // namespace
}  // namespace isocast::faults
