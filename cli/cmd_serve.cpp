// `isocast serve`: the rendering service and web viewer (server/README.md).
#include <atomic>
#include <chrono>
#include <csignal>
#include <cstdio>
#include <cstdlib>
#include <memory>
#include <thread>

#include "cli/command.h"
#include "server/config.h"
#include "server/server.h"

namespace isocast::cli {
namespace {

struct ServeOptions {
  std::string data, bind, config, token, token_file, orthanc, dicomweb;
  int port = 8080;
};

std::atomic<bool> g_stop{false};
extern "C" void on_signal(int) { g_stop = true; }

void run_serve(const ServeOptions& opt, const CLI::App& cmd) {
  server::ServerConfig config;
  // The configuration file first; options given on the command line win.
  if (!opt.config.empty()) server::apply_config_file(opt.config, &config);
  if (cmd.count("--data")) config.data = opt.data;
  if (cmd.count("--bind")) config.bind = opt.bind;
  if (cmd.count("--port")) config.port = opt.port;
  // The token: --token or --token-file, else $ISOCAST_TOKEN, else the
  // configuration file's token or token_file.
  if (cmd.count("--token")) {
    config.token = opt.token;
    config.token_file.clear();
    std::fprintf(stderr,
                 "isocast serve: warning: --token is visible to every user of this machine (ps); "
                 "prefer ISOCAST_TOKEN or --token-file\n");
  } else if (cmd.count("--token-file")) {
    config.token_file = opt.token_file;
  } else if (const char* env = std::getenv("ISOCAST_TOKEN"); env && *env) {
    config.token = env;
    config.token_file.clear();
  }
  server::load_token(&config);
  server::load_source_auth(&config);
  if (cmd.count("--orthanc")) config.orthanc = opt.orthanc;
  if (cmd.count("--dicomweb")) config.dicomweb = opt.dicomweb;
  server::Server srv(config);
  srv.start();
  std::signal(SIGINT, on_signal);
  std::signal(SIGTERM, on_signal);
  // The token is never printed whole (logs keep stdout): the viewer takes it
  // from the URL fragment the operator adds.
  std::printf("isocast serve: viewer at %s\n", srv.url().c_str());
  if (!config.token.empty())
    std::printf("isocast serve: a bearer token is required on /v1; open the viewer at %s#token=<token>\n",
                srv.url().c_str());
  std::fflush(stdout);
  while (!g_stop && srv.running()) std::this_thread::sleep_for(std::chrono::milliseconds(100));
  // Drain: stop accepting, let the requests in flight answer (bounded).
  std::printf("isocast serve: stopping, draining requests in flight (at most %g s)\n", config.drain_timeout_s);
  std::fflush(stdout);
  const int drained = srv.drain(config.drain_timeout_s);
  std::printf("isocast serve: stopped (%d request%s in flight when it began)\n", drained, drained == 1 ? "" : "s");
  std::fflush(stdout);
}

void add_serve_command(CLI::App& app) {
  auto opt = std::make_shared<ServeOptions>();
  CLI::App* cmd = app.add_subcommand("serve", "Serve renders over HTTP (JSON API under /v1) and the web viewer");
  cmd->add_option("--data", opt->data, "Folder volumes may be loaded from (never written)");
  cmd->add_option("--port", opt->port, "TCP port (0: any free port; default 8080)")->check(CLI::Range(0, 65535));
  cmd->add_option("--orthanc", opt->orthanc, "Orthanc server to load series from (http://host:port)");
  cmd->add_option("--dicomweb", opt->dicomweb,
                  "DICOMweb root to retrieve series from (default: the Orthanc URL + /dicom-web)");
  cmd->add_option("--bind", opt->bind, "Address to listen on (default 127.0.0.1)");
  cmd->add_option("--config", opt->config, "JSON configuration file (server/README.md)");
  cmd->add_option("--token", opt->token,
                  "Require 'Authorization: Bearer TOKEN' on /v1 (visible in ps: prefer ISOCAST_TOKEN or --token-file)");
  cmd->add_option("--token-file", opt->token_file, "Read the bearer token from this file");
  cmd->callback([opt, cmd] { run_serve(*opt, *cmd); });
}

}  // namespace

ISOCAST_COMMAND("serve", add_serve_command);

}  // namespace isocast::cli
