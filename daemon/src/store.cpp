// SPDX-License-Identifier: GPL-3.0-or-later
#include "lithoscan/daemon/store.hpp"

#include <sqlite3.h>

#include <fmt/format.h>

#include "lithoscan/core/crash_point.hpp"

namespace lithoscan::daemon {
namespace {

constexpr const char* kSchema = R"sql(
CREATE TABLE IF NOT EXISTS runs (
  id TEXT PRIMARY KEY,
  ord INTEGER NOT NULL UNIQUE,
  state TEXT NOT NULL,
  name TEXT NOT NULL DEFAULT '',
  plan TEXT NOT NULL,
  created TEXT NOT NULL,
  started TEXT NOT NULL DEFAULT '',
  ended TEXT NOT NULL DEFAULT '',
  slices_planned INTEGER NOT NULL,
  slices_stored INTEGER NOT NULL DEFAULT 0,
  resumes INTEGER NOT NULL DEFAULT 0,
  reason_code TEXT NOT NULL DEFAULT '',
  reason TEXT NOT NULL DEFAULT '',
  report TEXT NOT NULL DEFAULT '{}'
);
CREATE TABLE IF NOT EXISTS journal (
  run_id TEXT NOT NULL REFERENCES runs(id),
  slice INTEGER NOT NULL,
  z_um REAL NOT NULL,
  stored_at TEXT NOT NULL,
  recovered INTEGER NOT NULL DEFAULT 0,
  PRIMARY KEY (run_id, slice)
);
CREATE TABLE IF NOT EXISTS sectors (
  run_id TEXT NOT NULL REFERENCES runs(id),
  seq_index INTEGER NOT NULL,
  station INTEGER NOT NULL,
  sector INTEGER NOT NULL,
  points INTEGER NOT NULL,
  file TEXT NOT NULL,
  stored_at TEXT NOT NULL,
  recovered INTEGER NOT NULL DEFAULT 0,
  PRIMARY KEY (run_id, seq_index)
);
CREATE TABLE IF NOT EXISTS audit (
  id INTEGER PRIMARY KEY AUTOINCREMENT,
  time TEXT NOT NULL,
  actor TEXT NOT NULL,
  action TEXT NOT NULL,
  target TEXT NOT NULL,
  old_value TEXT,
  new_value TEXT,
  status INTEGER NOT NULL
);
CREATE TABLE IF NOT EXISTS lifecycle (
  run_id TEXT PRIMARY KEY REFERENCES runs(id),
  fetched_at TEXT NOT NULL DEFAULT '',
  archived_to TEXT NOT NULL DEFAULT '',
  deleted_at TEXT NOT NULL DEFAULT '',
  note TEXT NOT NULL DEFAULT ''
);
CREATE TABLE IF NOT EXISTS documents (
  run_id TEXT NOT NULL REFERENCES runs(id),
  seq INTEGER NOT NULL,
  kind TEXT NOT NULL,
  body TEXT NOT NULL,
  PRIMARY KEY (run_id, seq)
);
)sql";

// A prepared statement that finalises itself.
class Statement {
 public:
  Statement(sqlite3* db, const char* sql) : db_(db) { rc_ = sqlite3_prepare_v2(db, sql, -1, &stmt_, nullptr); }
  ~Statement() { sqlite3_finalize(stmt_); }
  Statement(const Statement&) = delete;
  Statement& operator=(const Statement&) = delete;
  [[nodiscard]] bool ok() const { return rc_ == SQLITE_OK; }
  void bind(int i, const std::string& v) { sqlite3_bind_text(stmt_, i, v.data(), static_cast<int>(v.size()), SQLITE_TRANSIENT); }
  void bind(int i, std::int64_t v) { sqlite3_bind_int64(stmt_, i, v); }
  void bind(int i, double v) { sqlite3_bind_double(stmt_, i, v); }
  int step() { return sqlite3_step(stmt_); }
  [[nodiscard]] std::string text(int col) const {
    const auto* p = sqlite3_column_text(stmt_, col);
    return p ? std::string(reinterpret_cast<const char*>(p), static_cast<std::size_t>(sqlite3_column_bytes(stmt_, col))) : std::string();
  }
  [[nodiscard]] std::int64_t integer(int col) const { return sqlite3_column_int64(stmt_, col); }
  [[nodiscard]] double real(int col) const { return sqlite3_column_double(stmt_, col); }
  [[nodiscard]] std::string error() const { return sqlite3_errmsg(db_); }

 private:
  sqlite3* db_;
  sqlite3_stmt* stmt_ = nullptr;
  int rc_ = SQLITE_ERROR;
};

Error db_error(sqlite3* db, std::string_view what) { return Error{Errc::io_error, fmt::format("run store: {}: {}", what, sqlite3_errmsg(db))}; }

}  // namespace

bool is_terminal_state(std::string_view s) noexcept {
  return s == kDone || s == kFailed || s == kAborted || s == kInterrupted;
}

Result<std::unique_ptr<RunStore>> RunStore::open(const std::filesystem::path& file) {
  sqlite3* db = nullptr;
  if (sqlite3_open_v2(file.c_str(), &db, SQLITE_OPEN_READWRITE | SQLITE_OPEN_CREATE | SQLITE_OPEN_FULLMUTEX, nullptr) != SQLITE_OK) {
    Error e{Errc::io_error, fmt::format("{}: cannot open the run store: {}", file.string(), db ? sqlite3_errmsg(db) : "out of memory")};
    sqlite3_close(db);
    return fail(e);
  }
  std::unique_ptr<RunStore> store(new RunStore(db));
  sqlite3_busy_timeout(db, 5000);
  // WAL: readers never block the writer; synchronous=NORMAL keeps every commit across a process crash
  // (kill -9); the slices themselves are fsync'd in the stack before their journal row is written.
  LITHOSCAN_TRY(store->exec("PRAGMA journal_mode=WAL; PRAGMA synchronous=NORMAL; PRAGMA foreign_keys=ON;"));
  LITHOSCAN_TRY(store->exec(kSchema));
  // The schema's version (docs/file-formats.md, "The run store"): 1 had no audit table and no version;
  // every table above is created if missing, so opening a version-1 file migrates it.
  {
    Statement v(db, "PRAGMA user_version");
    if (!v.ok() || v.step() != SQLITE_ROW) return fail(db_error(db, "schema version"));
    const auto version = v.integer(0);
    if (version > kSchemaVersion) {
      return fail(Errc::invalid_argument, "{}: the run store has schema version {}, newer than this lithoscand's {}: use the newer version",
                  file.string(), version, kSchemaVersion);
    }
  }
  LITHOSCAN_TRY(store->exec(fmt::format("PRAGMA user_version = {}", kSchemaVersion).c_str()));
  return store;
}

RunStore::~RunStore() { sqlite3_close(db_); }

Result<void> RunStore::exec(const char* sql) const {
  char* msg = nullptr;
  if (sqlite3_exec(db_, sql, nullptr, nullptr, &msg) != SQLITE_OK) {
    Error e{Errc::io_error, fmt::format("run store: {}", msg ? msg : "error")};
    sqlite3_free(msg);
    return fail(e);
  }
  return {};
}

Result<void> RunStore::insert_run(RunRecord& run) {
  std::lock_guard lock(mutex_);
  Statement next(db_, "SELECT COALESCE(MAX(ord), 0) + 1 FROM runs");
  if (!next.ok() || next.step() != SQLITE_ROW) return fail(db_error(db_, "next order"));
  run.order = next.integer(0);
  Statement s(db_,
              "INSERT INTO runs (id, ord, state, name, plan, created, started, ended, slices_planned, slices_stored, resumes, "
              "reason_code, reason, report) VALUES (?,?,?,?,?,?,?,?,?,?,?,?,?,?)");
  if (!s.ok()) return fail(db_error(db_, "insert run"));
  s.bind(1, run.id);
  s.bind(2, run.order);
  s.bind(3, run.state);
  s.bind(4, run.name);
  s.bind(5, run.plan);
  s.bind(6, run.created);
  s.bind(7, run.started);
  s.bind(8, run.ended);
  s.bind(9, std::int64_t{run.slices_planned});
  s.bind(10, std::int64_t{run.slices_stored});
  s.bind(11, std::int64_t{run.resumes});
  s.bind(12, run.reason_code);
  s.bind(13, run.reason);
  s.bind(14, run.report.dump());
  if (s.step() != SQLITE_DONE) return fail(db_error(db_, "insert run " + run.id));
  return {};
}

Result<void> RunStore::update_run(const RunRecord& run) {
  std::lock_guard lock(mutex_);
  Statement s(db_,
              "UPDATE runs SET state=?, started=?, ended=?, slices_stored=MAX(slices_stored, ?), resumes=?, reason_code=?, reason=?, report=?, "
              "slices_planned=? WHERE id=?");
  if (!s.ok()) return fail(db_error(db_, "update run"));
  s.bind(1, run.state);
  s.bind(2, run.started);
  s.bind(3, run.ended);
  s.bind(4, std::int64_t{run.slices_stored});
  s.bind(5, std::int64_t{run.resumes});
  s.bind(6, run.reason_code);
  s.bind(7, run.reason);
  s.bind(8, run.report.dump());
  s.bind(9, std::int64_t{run.slices_planned});  // a laser scan's count, corrected once the scanner says
  s.bind(10, run.id);
  if (s.step() != SQLITE_DONE) return fail(db_error(db_, "update run " + run.id));
  return {};
}

Result<std::vector<RunRecord>> RunStore::load_runs() const {
  std::lock_guard lock(mutex_);
  Statement s(db_,
              "SELECT id, ord, state, name, plan, created, started, ended, slices_planned, slices_stored, resumes, reason_code, "
              "reason, report FROM runs ORDER BY ord");
  if (!s.ok()) return fail(db_error(db_, "load runs"));
  std::vector<RunRecord> out;
  int rc = 0;
  while ((rc = s.step()) == SQLITE_ROW) {
    RunRecord r;
    r.id = s.text(0);
    r.order = s.integer(1);
    r.state = s.text(2);
    r.name = s.text(3);
    r.plan = s.text(4);
    r.created = s.text(5);
    r.started = s.text(6);
    r.ended = s.text(7);
    r.slices_planned = static_cast<std::uint32_t>(s.integer(8));
    r.slices_stored = static_cast<std::uint32_t>(s.integer(9));
    r.resumes = static_cast<std::uint32_t>(s.integer(10));
    r.reason_code = s.text(11);
    r.reason = s.text(12);
    r.report = nlohmann::json::parse(s.text(13), nullptr, false);
    if (r.report.is_discarded()) r.report = nlohmann::json::object();
    out.push_back(std::move(r));
  }
  if (rc != SQLITE_DONE) return fail(db_error(db_, "load runs"));
  return out;
}

Result<void> RunStore::record(const std::string& run_id, std::uint32_t stored_count, const std::function<bool()>& insert_row,
                              const StoredDocument& doc) {
  std::lock_guard lock(mutex_);
  LITHOSCAN_TRY(exec("BEGIN IMMEDIATE"));
  auto rollback = [&](std::string_view what) {
    Error e = db_error(db_, what);
    (void)exec("ROLLBACK");
    return fail(e);
  };
  if (!insert_row()) return rollback("journal");
  {
    Statement s(db_, "UPDATE runs SET slices_stored = MAX(slices_stored, ?) WHERE id = ?");
    if (!s.ok()) return rollback("stored count");
    s.bind(1, std::int64_t{stored_count});
    s.bind(2, run_id);
    if (s.step() != SQLITE_DONE) return rollback("stored count");
  }
  {
    Statement s(db_, "INSERT INTO documents (run_id, seq, kind, body) VALUES (?,?,?,?)");
    if (!s.ok()) return rollback("document");
    s.bind(1, run_id);
    s.bind(2, static_cast<std::int64_t>(doc.seq));
    s.bind(3, doc.kind);
    s.bind(4, doc.body);
    if (s.step() != SQLITE_DONE) return rollback("document");
  }
  crash::point(crash::Point::journal_commit);
  return exec("COMMIT");
}

Result<void> RunStore::record_slice(const std::string& run_id, const JournalRow& row, const StoredDocument& doc) {
  return record(run_id, row.slice + 1, [&] {
    // INSERT OR IGNORE: a slice is journalled once, whatever a resume replays.
    Statement s(db_, "INSERT OR IGNORE INTO journal (run_id, slice, z_um, stored_at, recovered) VALUES (?,?,?,?,?)");
    if (!s.ok()) return false;
    s.bind(1, run_id);
    s.bind(2, std::int64_t{row.slice});
    s.bind(3, row.z_um);
    s.bind(4, row.stored_at);
    s.bind(5, std::int64_t{row.recovered ? 1 : 0});
    return s.step() == SQLITE_DONE;
  }, doc);
}

Result<void> RunStore::record_sector(const std::string& run_id, const SectorRow& row, const StoredDocument& doc) {
  return record(run_id, row.index + 1, [&] {
    Statement s(db_,
                "INSERT OR IGNORE INTO sectors (run_id, seq_index, station, sector, points, file, stored_at, recovered) "
                "VALUES (?,?,?,?,?,?,?,?)");
    if (!s.ok()) return false;
    s.bind(1, run_id);
    s.bind(2, std::int64_t{row.index});
    s.bind(3, std::int64_t{row.station});
    s.bind(4, std::int64_t{row.sector});
    s.bind(5, static_cast<std::int64_t>(row.points));
    s.bind(6, row.file);
    s.bind(7, row.stored_at);
    s.bind(8, std::int64_t{row.recovered ? 1 : 0});
    return s.step() == SQLITE_DONE;
  }, doc);
}

Result<std::vector<SectorRow>> RunStore::sector_journal(const std::string& run_id) const {
  std::lock_guard lock(mutex_);
  Statement s(db_, "SELECT seq_index, station, sector, points, file, stored_at, recovered FROM sectors WHERE run_id = ? ORDER BY seq_index");
  if (!s.ok()) return fail(db_error(db_, "sector journal"));
  s.bind(1, run_id);
  std::vector<SectorRow> out;
  int rc = 0;
  while ((rc = s.step()) == SQLITE_ROW) {
    out.push_back({static_cast<std::uint32_t>(s.integer(0)), static_cast<std::uint32_t>(s.integer(1)),
                   static_cast<std::uint32_t>(s.integer(2)), static_cast<std::uint64_t>(s.integer(3)), s.text(4), s.text(5),
                   s.integer(6) != 0});
  }
  if (rc != SQLITE_DONE) return fail(db_error(db_, "sector journal"));
  return out;
}

Result<void> RunStore::add_document(const std::string& run_id, const StoredDocument& doc) {
  std::lock_guard lock(mutex_);
  Statement s(db_, "INSERT INTO documents (run_id, seq, kind, body) VALUES (?,?,?,?)");
  if (!s.ok()) return fail(db_error(db_, "document"));
  s.bind(1, run_id);
  s.bind(2, static_cast<std::int64_t>(doc.seq));
  s.bind(3, doc.kind);
  s.bind(4, doc.body);
  if (s.step() != SQLITE_DONE) return fail(db_error(db_, "document"));
  return {};
}

Result<void> RunStore::replace_document(const std::string& run_id, const StoredDocument& doc) {
  std::lock_guard lock(mutex_);
  Statement s(db_, "UPDATE documents SET kind = ?, body = ? WHERE run_id = ? AND seq = ?");
  if (!s.ok()) return fail(db_error(db_, "document"));
  s.bind(1, doc.kind);
  s.bind(2, doc.body);
  s.bind(3, run_id);
  s.bind(4, static_cast<std::int64_t>(doc.seq));
  if (s.step() != SQLITE_DONE) return fail(db_error(db_, "document"));
  return {};
}

Result<std::vector<StoredDocument>> RunStore::documents(const std::string& run_id, std::uint64_t from, std::size_t limit) const {
  std::lock_guard lock(mutex_);
  Statement s(db_, "SELECT seq, kind, body FROM documents WHERE run_id = ? AND seq >= ? ORDER BY seq LIMIT ?");
  if (!s.ok()) return fail(db_error(db_, "documents"));
  s.bind(1, run_id);
  s.bind(2, static_cast<std::int64_t>(from));
  s.bind(3, static_cast<std::int64_t>(limit));
  std::vector<StoredDocument> out;
  int rc = 0;
  while ((rc = s.step()) == SQLITE_ROW) out.push_back({static_cast<std::uint64_t>(s.integer(0)), s.text(1), s.text(2)});
  if (rc != SQLITE_DONE) return fail(db_error(db_, "documents"));
  return out;
}

Result<std::uint64_t> RunStore::last_seq(const std::string& run_id) const {
  std::lock_guard lock(mutex_);
  Statement s(db_, "SELECT COALESCE(MAX(seq), 0) FROM documents WHERE run_id = ?");
  if (!s.ok()) return fail(db_error(db_, "last seq"));
  s.bind(1, run_id);
  if (s.step() != SQLITE_ROW) return fail(db_error(db_, "last seq"));
  return static_cast<std::uint64_t>(s.integer(0));
}

Result<std::vector<JournalRow>> RunStore::journal(const std::string& run_id) const {
  std::lock_guard lock(mutex_);
  Statement s(db_, "SELECT slice, z_um, stored_at, recovered FROM journal WHERE run_id = ? ORDER BY slice");
  if (!s.ok()) return fail(db_error(db_, "journal"));
  s.bind(1, run_id);
  std::vector<JournalRow> out;
  int rc = 0;
  while ((rc = s.step()) == SQLITE_ROW) {
    out.push_back({static_cast<std::uint32_t>(s.integer(0)), s.real(1), s.text(2), s.integer(3) != 0});
  }
  if (rc != SQLITE_DONE) return fail(db_error(db_, "journal"));
  return out;
}

Result<void> RunStore::add_audit(const AuditEntry& e) {
  std::lock_guard lock(mutex_);
  Statement s(db_, "INSERT INTO audit (time, actor, action, target, old_value, new_value, status) VALUES (?,?,?,?,?,?,?)");
  if (!s.ok()) return fail(db_error(db_, "audit"));
  s.bind(1, e.time);
  s.bind(2, e.actor);
  s.bind(3, e.action);
  s.bind(4, e.target);
  s.bind(5, e.old_value);
  s.bind(6, e.new_value);
  s.bind(7, static_cast<std::int64_t>(e.status));
  if (s.step() != SQLITE_DONE) return fail(db_error(db_, "audit"));
  return {};
}

Result<std::uint64_t> RunStore::trim_audit(const std::string& before) {
  std::lock_guard lock(mutex_);
  Statement s(db_, "DELETE FROM audit WHERE time < ?");
  if (!s.ok()) return fail(db_error(db_, "audit"));
  s.bind(1, before);
  if (s.step() != SQLITE_DONE) return fail(db_error(db_, "audit"));
  return static_cast<std::uint64_t>(sqlite3_changes(db_));
}

Result<std::vector<AuditEntry>> RunStore::audit(std::int64_t after_id, std::size_t limit) const {
  std::lock_guard lock(mutex_);
  Statement s(db_, "SELECT id, time, actor, action, target, old_value, new_value, status FROM audit WHERE id > ? ORDER BY id LIMIT ?");
  if (!s.ok()) return fail(db_error(db_, "audit"));
  s.bind(1, after_id);
  s.bind(2, static_cast<std::int64_t>(limit));
  std::vector<AuditEntry> out;
  int rc = 0;
  while ((rc = s.step()) == SQLITE_ROW) {
    out.push_back({s.integer(0), s.text(1), s.text(2), s.text(3), s.text(4), s.text(5), s.text(6), static_cast<int>(s.integer(7))});
  }
  if (rc != SQLITE_DONE) return fail(db_error(db_, "audit"));
  return out;
}

}  // namespace lithoscan::daemon

namespace lithoscan::daemon {

Result<void> RunStore::set_lifecycle(const std::string& run_id, const RunLifecycle& l) {
  std::lock_guard lock(mutex_);
  Statement s(db_,
              "INSERT INTO lifecycle (run_id, fetched_at, archived_to, deleted_at, note) VALUES (?,?,?,?,?) "
              "ON CONFLICT(run_id) DO UPDATE SET fetched_at = excluded.fetched_at, archived_to = excluded.archived_to, "
              "deleted_at = excluded.deleted_at, note = excluded.note");
  if (!s.ok()) return fail(db_error(db_, "lifecycle"));
  s.bind(1, run_id);
  s.bind(2, l.fetched_at);
  s.bind(3, l.archived_to);
  s.bind(4, l.deleted_at);
  s.bind(5, l.note);
  if (s.step() != SQLITE_DONE) return fail(db_error(db_, "lifecycle"));
  return {};
}

Result<std::map<std::string, RunLifecycle>> RunStore::lifecycles() const {
  std::lock_guard lock(mutex_);
  Statement s(db_, "SELECT run_id, fetched_at, archived_to, deleted_at, note FROM lifecycle");
  if (!s.ok()) return fail(db_error(db_, "lifecycle"));
  std::map<std::string, RunLifecycle> out;
  int rc = 0;
  while ((rc = s.step()) == SQLITE_ROW) out[s.text(0)] = RunLifecycle{s.text(1), s.text(2), s.text(3), s.text(4)};
  if (rc != SQLITE_DONE) return fail(db_error(db_, "lifecycle"));
  return out;
}

}  // namespace lithoscan::daemon
