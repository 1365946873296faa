// SPDX-License-Identifier: GPL-3.0-or-later
// lithoscan fetch RUN FILE [-o OUT]: downloads a file of a run folder from lithoscand (FILE as
// `lithoscan fetch RUN --list` shows it, e.g. results/summary/mip-fluorescence.png). The download
// goes to OUT.part and is renamed when complete.
#include <cstdio>
#include <filesystem>
#include <fstream>

#include <fmt/format.h>

#include "client.hpp"
#include "common.hpp"

namespace lithoscan::cli {
namespace {

int fetch(const ServerOptions& server, const std::string& run, const std::string& file, std::string out, bool list) {
  ApiClient client(server);
  if (list || file.empty()) {
    auto r = client.get("/api/v1/runs/" + run + "/files");
    if (!r) return report(r.error());
    for (const auto& f : (*r)["files"]) fmt::print("{:>12}  {}\n", f.value("bytes", 0ull), f.value("path", ""));
    return kExitOk;
  }
  if (out.empty()) out = std::filesystem::path(file).filename().string();
  const std::string part = out + ".part";
  std::ofstream os(part, std::ios::binary | std::ios::trunc);
  if (!os) return report(Error{Errc::io_error, fmt::format("{}: cannot write", part)});
  auto r = client.download("/api/v1/runs/" + run + "/files/" + file, [&](const char* data, std::size_t n) {
    os.write(data, static_cast<std::streamsize>(n));
    return static_cast<bool>(os);
  });
  os.close();
  std::error_code ec;
  if (!r) {
    std::filesystem::remove(part, ec);
    return report(r.error());
  }
  std::filesystem::rename(part, out, ec);
  if (ec) return report(Error{Errc::io_error, fmt::format("{}: {}", out, ec.message())});
  fmt::print("{} ({} bytes)\n", out, *r);
  return kExitOk;
}

const RegisterCommand registered_fetch([](CLI::App& app, int& exit_code) {
  struct Options {
    ServerOptions server;
    std::string run, file, out;
    bool list = false;
  };
  auto o = std::make_shared<Options>();
  auto* cmd = app.add_subcommand("fetch", "Download a file of a run folder from lithoscand");
  o->server.add_to(*cmd);
  cmd->add_option("run", o->run, "Run id")->required();
  cmd->add_option("file", o->file, "File inside the run folder, e.g. stack.ome.tif or results/summary/mip-fluorescence.png");
  cmd->add_option("-o,--out", o->out, "Where to write it (default: the file's name in the current folder)");
  cmd->add_flag("--list", o->list, "List the run's files instead");
  cmd->callback([o, &exit_code] { exit_code = fetch(o->server, o->run, o->file, o->out, o->list); });
});

}  // namespace
}  // namespace lithoscan::cli
