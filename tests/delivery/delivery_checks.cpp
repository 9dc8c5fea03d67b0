#include "tests/delivery/delivery_checks.h"

#include <algorithm>
#include <cctype>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <regex>
#include <sstream>

namespace isocast::delivery {
namespace {

std::string trim(const std::string& s) {
  const auto b = s.find_first_not_of(" \t\r\n");
  if (b == std::string::npos) return "";
  const auto e = s.find_last_not_of(" \t\r\n");
  return s.substr(b, e - b + 1);
}

std::vector<std::string> lines_of(const std::string& text) {
  std::vector<std::string> out;
  std::istringstream in(text);
  for (std::string line; std::getline(in, line);) out.push_back(line);
  return out;
}

std::vector<std::string> split_words(const std::string& s) {
  std::vector<std::string> out;
  std::istringstream in(s);
  for (std::string w; in >> w;) out.push_back(w);
  return out;
}

// Index of the last instruction with `keyword` (-1: none).
int last_of(const std::vector<Instruction>& d, const std::string& keyword) {
  for (int i = static_cast<int>(d.size()) - 1; i >= 0; --i)
    if (d[i].keyword == keyword) return i;
  return -1;
}

}  // namespace

std::vector<Instruction> parse_dockerfile(const std::string& text) {
  std::vector<Instruction> out;
  std::string pending;  // an instruction continued over lines ending in '\'
  for (const std::string& raw : lines_of(text)) {
    const std::string line = trim(raw);
    if (line.empty() || line[0] == '#') continue;  // comments, also inside continuations
    const bool continued = line.back() == '\\';
    pending += (pending.empty() ? "" : " ") + (continued ? trim(line.substr(0, line.size() - 1)) : line);
    if (continued) continue;
    const auto space = pending.find_first_of(" \t");
    Instruction ins;
    ins.keyword = pending.substr(0, space);
    std::transform(ins.keyword.begin(), ins.keyword.end(), ins.keyword.begin(),
                   [](unsigned char c) { return static_cast<char>(std::toupper(c)); });
    ins.args = space == std::string::npos ? "" : trim(pending.substr(space));
    out.push_back(ins);
    pending.clear();
  }
  return out;
}

std::vector<std::string> command_words(const std::string& args) {
  if (!args.empty() && args[0] == '[') {
    const nlohmann::json j = nlohmann::json::parse(args, nullptr, false);
    std::vector<std::string> out;
    if (j.is_array())
      for (const auto& w : j)
        if (w.is_string()) out.push_back(w.get<std::string>());
    return out;
  }
  return split_words(args);
}

std::set<std::string> setup_scripts_named(const std::string& text) {
  static const std::regex script(R"(scripts/[A-Za-z0-9_.\-]*setup[A-Za-z0-9_.\-]*\.sh)");
  std::set<std::string> out;
  for (std::sregex_iterator it(text.begin(), text.end(), script), end; it != end; ++it) out.insert(it->str());
  return out;
}

std::string build_dir_of_setup(const std::string& setup_sh) {
  static const std::regex configure(R"(cmake\s+-S\s+\S+\s+-B\s+(\S+))");
  std::smatch m;
  return std::regex_search(setup_sh, m, configure) ? m[1].str() : "";
}

std::string readme_test_command(const std::string& readme) {
  const std::vector<std::string> lines = lines_of(readme);
  for (std::size_t i = 0; i < lines.size(); ++i) {
    if (trim(lines[i]).rfind("Test it", 0) != 0) continue;
    for (std::size_t k = i + 1; k < lines.size(); ++k) {
      if (trim(lines[k]).rfind("#", 0) == 0) break;  // next section
      const bool indented = lines[k].rfind("    ", 0) == 0 || lines[k].rfind("\t", 0) == 0;
      if (indented && !trim(lines[k]).empty()) return trim(lines[k]);
    }
  }
  return "";
}

std::string check_debian12_base(const std::vector<Instruction>& d) {
  const int from = last_of(d, "FROM");
  if (from < 0) return "no FROM";
  const std::vector<std::string> w = split_words(d[from].args);
  std::string image = w.empty() ? "" : w[0];
  for (std::size_t i = 0; i + 1 < w.size() && image.rfind("--", 0) == 0; ++i) image = w[i + 1];  // --platform=...
  static const std::regex debian12(R"(((docker\.io/)?(library/)?)debian:(12|bookworm)([.\-][A-Za-z0-9.\-]*)?(@sha256:[0-9a-f]+)?)");
  if (!std::regex_match(image, debian12)) return "the base image is " + image + ", not Debian 12";
  return "";
}

std::string check_same_setup(const std::vector<Instruction>& d, const std::string& readme) {
  std::set<std::string> docker;
  for (const Instruction& i : d)
    if (i.keyword == "RUN")
      for (const std::string& s : setup_scripts_named(i.args)) docker.insert(s);
  const std::set<std::string> named = setup_scripts_named(readme);
  auto list = [](const std::set<std::string>& s) {
    std::string out;
    for (const std::string& x : s) out += (out.empty() ? "" : ", ") + x;
    return out.empty() ? "none" : out;
  };
  if (docker.empty()) return "the Dockerfile runs no set-up script";
  if (named.empty()) return "the README names no set-up script";
  if (docker != named) return "the Dockerfile runs " + list(docker) + " but the README names " + list(named);
  return "";
}

std::string check_tests_at_build(const std::vector<Instruction>& d, const std::string& build_dir) {
  bool set_up = false;
  for (const Instruction& i : d) {
    if (i.keyword != "RUN") continue;
    std::string rest = i.args;
    if (!set_up) {
      const std::set<std::string> s = setup_scripts_named(rest);
      if (s.empty()) continue;
      set_up = true;
      rest = rest.substr(rest.find(*s.begin()) + s.begin()->size());  // what runs after the set-up
    }
    if (rest.find("scripts/test.sh") != std::string::npos) return "";
    const std::vector<std::string> w = split_words(rest);
    for (std::size_t k = 0; k < w.size(); ++k) {
      if (w[k] != "ctest") continue;
      std::string dir;
      for (std::size_t m = k + 1; m + 1 < w.size() && w[m] != "&&" && w[m] != ";"; ++m)
        if (w[m] == "--test-dir") dir = w[m + 1];
      if (dir == build_dir) return "";
      return "ctest runs in \"" + dir + "\", but the set-up builds into \"" + build_dir + "\"";
    }
  }
  return set_up ? "no RUN after the set-up runs the tests" : "no RUN runs the set-up";
}

std::string check_serves_as_non_root(const std::vector<Instruction>& d, const std::string& build_dir) {
  const int user = last_of(d, "USER");
  if (user < 0) return "no USER: the container runs as root";
  const std::string name = split_words(d[user].args + " ")[0];
  const std::string account = name.substr(0, name.find(':'));
  if (account == "root" || account == "0") return "USER " + name + " is root";
  bool created = false;
  for (int i = 0; i < user; ++i) {
    if (d[i].keyword != "RUN") continue;
    const std::vector<std::string> w = split_words(d[i].args);
    const bool adds = std::any_of(w.begin(), w.end(), [](const std::string& x) { return x == "useradd" || x == "adduser"; });
    created |= adds && std::find(w.begin(), w.end(), account) != w.end();
  }
  if (!created) return "USER " + account + " is not created by a RUN before it";
  const int entry = last_of(d, "ENTRYPOINT"), cmd = last_of(d, "CMD");
  std::vector<std::string> argv = entry >= 0 ? command_words(d[entry].args) : std::vector<std::string>{};
  if (cmd >= 0)
    for (const std::string& w : command_words(d[cmd].args)) argv.push_back(w);
  if (argv.size() < 2 || std::filesystem::path(argv[0]).filename() != "isocast" || argv[1] != "serve")
    return "the container does not start `isocast serve`";
  // The executable is the one the set-up built, under WORKDIR.
  const int workdir = last_of(d, "WORKDIR");
  const std::filesystem::path want =
      (std::filesystem::path(workdir >= 0 ? d[workdir].args : "/") / build_dir / "cli" / "isocast").lexically_normal();
  if (std::filesystem::path(argv[0]).is_absolute() && std::filesystem::path(argv[0]).lexically_normal() != want)
    return "the entry point " + argv[0] + " is not the built " + want.string();
  // Reachable from outside the container on the port it exposes.
  for (std::size_t k = 2; k + 1 < argv.size(); ++k) {
    if (argv[k] == "--bind" && (argv[k + 1] == "127.0.0.1" || argv[k + 1] == "::1" || argv[k + 1] == "localhost"))
      return "isocast serve binds " + argv[k + 1] + ": unreachable from outside the container";
    const int expose = last_of(d, "EXPOSE");
    if (argv[k] == "--port" && expose >= 0 && split_words(d[expose].args + " ")[0] != argv[k + 1])
      return "EXPOSE " + d[expose].args + " but isocast serve listens on " + argv[k + 1];
  }
  return "";
}

std::string check_ci_runs(const std::string& run, const std::string& command) {
  if (command.empty()) return "no command to look for";
  for (const std::string& raw : lines_of(run)) {
    const std::string line = trim(raw);
    if (line.empty() || line[0] == '#') continue;
    if (line == command || line == "exec " + command) return "";
  }
  return "the CI entry point does not run `" + command + "`";
}

}  // namespace isocast::delivery
