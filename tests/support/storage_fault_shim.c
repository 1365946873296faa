// SPDX-License-Identifier: GPL-3.0-or-later
// An LD_PRELOAD shim for storage-fault tests (tests/integration/test_storage_faults.cpp): write(),
// pwrite(), writev(), fsync() and fdatasync() on files whose path contains LITHOSCAN_FAULT_PATH fail
// with LITHOSCAN_FAULT_ERRNO (ENOSPC, EIO or EROFS) once LITHOSCAN_FAULT_AFTER such calls have passed, for as
// long as the file LITHOSCAN_FAULT_FLAG exists (the disk is full; remove the file and space is back).
// LITHOSCAN_FAULT_CALLS picks the calls that fail: "write" (write, pwrite, writev, pwritev) and/or "sync"
// (fsync, fdatasync); both when unset. A slow disk: LITHOSCAN_SLOW_SYNC_MS makes fsync and fdatasync on
// files whose path contains LITHOSCAN_SLOW_SYNC_PATH take that much longer (group-commit tests).
// Everything else passes through untouched.
#define _GNU_SOURCE
#include <dlfcn.h>
#include <errno.h>
#include <stdatomic.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <sys/uio.h>
#include <unistd.h>

static atomic_long calls;

static int should_fail(int fd, int is_sync) {
  const char* path = getenv("LITHOSCAN_FAULT_PATH");
  const char* flag = getenv("LITHOSCAN_FAULT_FLAG");
  if (!path || !flag) return 0;
  const char* which = getenv("LITHOSCAN_FAULT_CALLS");
  if (which && !strstr(which, is_sync ? "sync" : "write")) return 0;
  char link[64], target[4096];
  snprintf(link, sizeof link, "/proc/self/fd/%d", fd);
  const ssize_t n = readlink(link, target, sizeof target - 1);
  if (n <= 0) return 0;
  target[n] = '\0';
  if (!strstr(target, path)) return 0;
  const long after = getenv("LITHOSCAN_FAULT_AFTER") ? atol(getenv("LITHOSCAN_FAULT_AFTER")) : 0;
  if (atomic_fetch_add(&calls, 1) < after) return 0;
  struct stat st;
  if (stat(flag, &st) != 0) return 0;  // space is back
  const char* e = getenv("LITHOSCAN_FAULT_ERRNO");
  errno = (e && strcmp(e, "EIO") == 0) ? EIO : (e && strcmp(e, "EROFS") == 0) ? EROFS : ENOSPC;
  return 1;
}

static void slow_sync(int fd) {
  const char* ms = getenv("LITHOSCAN_SLOW_SYNC_MS");
  const char* path = getenv("LITHOSCAN_SLOW_SYNC_PATH");
  if (!ms || !path) return;
  char link[64], target[4096];
  snprintf(link, sizeof link, "/proc/self/fd/%d", fd);
  const ssize_t n = readlink(link, target, sizeof target - 1);
  if (n <= 0) return;
  target[n] = '\0';
  if (strstr(target, path)) usleep((useconds_t)(atol(ms) * 1000));
}

#define NEXT(type, name, args) \
  static type(*next) args = NULL; \
  if (!next) next = (type(*) args)dlsym(RTLD_NEXT, name)

ssize_t write(int fd, const void* buf, size_t count) {
  NEXT(ssize_t, "write", (int, const void*, size_t));
  if (should_fail(fd, 0)) return -1;
  return next(fd, buf, count);
}

ssize_t pwrite(int fd, const void* buf, size_t count, off_t offset) {
  NEXT(ssize_t, "pwrite", (int, const void*, size_t, off_t));
  if (should_fail(fd, 0)) return -1;
  return next(fd, buf, count, offset);
}

ssize_t pwrite64(int fd, const void* buf, size_t count, off_t offset) {
  NEXT(ssize_t, "pwrite64", (int, const void*, size_t, off_t));
  if (should_fail(fd, 0)) return -1;
  return next(fd, buf, count, offset);
}

ssize_t writev(int fd, const struct iovec* iov, int n) {
  NEXT(ssize_t, "writev", (int, const struct iovec*, int));
  if (should_fail(fd, 0)) return -1;
  return next(fd, iov, n);
}

int fsync(int fd) {
  NEXT(int, "fsync", (int));
  if (should_fail(fd, 1)) return -1;
  slow_sync(fd);
  return next(fd);
}

int fdatasync(int fd) {
  NEXT(int, "fdatasync", (int));
  if (should_fail(fd, 1)) return -1;
  slow_sync(fd);
  return next(fd);
}

ssize_t pwritev(int fd, const struct iovec* iov, int n, off_t offset) {
  NEXT(ssize_t, "pwritev", (int, const struct iovec*, int, off_t));
  if (should_fail(fd, 0)) return -1;
  return next(fd, iov, n, offset);
}

ssize_t pwritev64(int fd, const struct iovec* iov, int n, off_t offset) {
  NEXT(ssize_t, "pwritev64", (int, const struct iovec*, int, off_t));
  if (should_fail(fd, 0)) return -1;
  return next(fd, iov, n, offset);
}
