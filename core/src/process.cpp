// SPDX-License-Identifier: GPL-3.0-or-later
#include "lithoscan/core/process.hpp"

#include <fcntl.h>
#include <poll.h>
#include <spawn.h>
#include <sys/wait.h>
#include <unistd.h>

#include <array>
#include <cerrno>
#include <csignal>
#include <cstdlib>
#include <cstring>
#include <string_view>
#include <thread>

#include <fmt/format.h>

extern char** environ;

namespace lithoscan {

std::optional<std::filesystem::path> find_program(const std::string& name) {
  if (name.empty()) return std::nullopt;
  if (name.find('/') != std::string::npos) {
    if (::access(name.c_str(), X_OK) == 0) return std::filesystem::path(name);
    return std::nullopt;
  }
  const char* path = std::getenv("PATH");
  std::string dirs = path ? path : "/usr/local/bin:/usr/bin:/bin";
  std::size_t pos = 0;
  for (;;) {
    const std::size_t colon = dirs.find(':', pos);
    const std::string_view dir = std::string_view(dirs).substr(pos, colon == std::string::npos ? std::string::npos : colon - pos);
    const std::filesystem::path candidate = std::filesystem::path(dir.empty() ? std::string_view(".") : dir) / name;
    if (::access(candidate.c_str(), X_OK) == 0 && !std::filesystem::is_directory(candidate)) return candidate;
    if (colon == std::string::npos) break;
    pos = colon + 1;
  }
  return std::nullopt;
}

std::string last_lines(const std::string& text, std::size_t lines) {
  std::size_t end = text.size();
  while (end > 0 && text[end - 1] == '\n') --end;
  std::size_t start = end;
  for (std::size_t n = 0; start > 0; --start) {
    if (text[start - 1] == '\n' && ++n == lines) break;
  }
  return text.substr(start, end - start);
}

Result<CommandResult> run_command(const std::vector<std::string>& argv, const CommandOptions& options) {
  if (argv.empty()) return std::unexpected(Error{Errc::invalid_argument, "run_command: no program"});
  const auto program = find_program(argv[0]);
  if (!program) return std::unexpected(Error{Errc::not_found, fmt::format("{}: not found (or not executable) in PATH", argv[0])});

  const auto started = std::chrono::steady_clock::now();
  int out_pipe[2] = {-1, -1}, err_pipe[2] = {-1, -1};
  int log_fd = -1;
  posix_spawn_file_actions_t actions;
  posix_spawn_file_actions_init(&actions);
  auto cleanup = [&] {
    posix_spawn_file_actions_destroy(&actions);
    for (int fd : {out_pipe[0], out_pipe[1], err_pipe[0], err_pipe[1], log_fd}) {
      if (fd >= 0) ::close(fd);
    }
  };
  if (options.log_file) {
    log_fd = ::open(options.log_file->c_str(), O_WRONLY | O_CREAT | O_APPEND | O_CLOEXEC, 0644);
    if (log_fd < 0) {
      const int e = errno;
      cleanup();
      return std::unexpected(Error{Errc::io_error, fmt::format("{}: cannot open the log: {}", options.log_file->string(), std::strerror(e))});
    }
    posix_spawn_file_actions_adddup2(&actions, log_fd, 1);
    posix_spawn_file_actions_adddup2(&actions, log_fd, 2);
  } else {
    if (::pipe2(out_pipe, O_CLOEXEC) != 0 || ::pipe2(err_pipe, O_CLOEXEC) != 0) {
      cleanup();
      return std::unexpected(Error{Errc::io_error, fmt::format("pipe: {}", std::strerror(errno))});
    }
    posix_spawn_file_actions_adddup2(&actions, out_pipe[1], 1);
    posix_spawn_file_actions_adddup2(&actions, err_pipe[1], 2);
  }
  posix_spawn_file_actions_addopen(&actions, 0, "/dev/null", O_RDONLY, 0);

  std::vector<std::string> env_strings;
  for (char** e = environ; e && *e; ++e) env_strings.emplace_back(*e);
  for (const auto& extra : options.environment) {
    const auto name = extra.substr(0, extra.find('=') + 1);
    std::erase_if(env_strings, [&](const std::string& s) { return s.rfind(name, 0) == 0; });
    env_strings.push_back(extra);
  }
  std::vector<char*> envp, args;
  for (auto& s : env_strings) envp.push_back(s.data());
  envp.push_back(nullptr);
  std::vector<std::string> arg_strings = argv;
  for (auto& s : arg_strings) args.push_back(s.data());
  args.push_back(nullptr);

  pid_t pid = 0;
  const int rc = ::posix_spawn(&pid, program->c_str(), &actions, nullptr, args.data(), envp.data());
  if (rc != 0) {
    cleanup();
    return std::unexpected(Error{Errc::not_found, fmt::format("{}: cannot start: {}", program->string(), std::strerror(rc))});
  }
  // The parent's copies of the write ends and the log go; the child holds its own.
  for (int* fd : {&out_pipe[1], &err_pipe[1], &log_fd}) {
    if (*fd >= 0) ::close(*fd);
    *fd = -1;
  }

  CommandResult result;
  const auto deadline = started + options.timeout;
  auto expired = [&] { return options.timeout.count() > 0 && std::chrono::steady_clock::now() >= deadline; };
  // Drain both pipes until they close (or the deadline), then reap.
  std::array<pollfd, 2> fds{pollfd{out_pipe[0], POLLIN, 0}, pollfd{err_pipe[0], POLLIN, 0}};
  std::array<std::string*, 2> into{&result.out, &result.err};
  while (fds[0].fd >= 0 || fds[1].fd >= 0) {
    if (expired()) {
      ::kill(pid, SIGKILL);
      result.timed_out = true;
      break;
    }
    const int n = ::poll(fds.data(), fds.size(), 100);
    if (n < 0 && errno != EINTR) break;
    for (std::size_t k = 0; k < fds.size(); ++k) {
      if (fds[k].fd < 0 || !(fds[k].revents & (POLLIN | POLLHUP | POLLERR))) continue;
      char buf[65536];
      const ssize_t got = ::read(fds[k].fd, buf, sizeof buf);
      if (got > 0) {
        into[k]->append(buf, static_cast<std::size_t>(got));
      } else if (got == 0 || errno != EINTR) {
        fds[k].fd = -1;
      }
    }
  }
  int status = 0;
  for (;;) {
    const pid_t w = ::waitpid(pid, &status, options.log_file ? WNOHANG : 0);
    if (w == pid) break;
    if (w < 0 && errno != EINTR) break;
    if (w == 0) {
      if (expired() && !result.timed_out) {
        ::kill(pid, SIGKILL);
        result.timed_out = true;
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(20));
    }
  }
  cleanup();
  if (WIFEXITED(status)) {
    result.exit_code = WEXITSTATUS(status);
  } else if (WIFSIGNALED(status)) {
    result.signal = WTERMSIG(status);
  }
  result.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - started).count();
  return result;
}

}  // namespace lithoscan
