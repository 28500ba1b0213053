// The server's Prometheus metrics. One ServerMetrics per server, registered
// on a registry the caller owns (no globals), so tests can read them.
#ifndef UNDRIVEN_SERVER_METRICS_H_
#define UNDRIVEN_SERVER_METRICS_H_

#include <cstdint>
#include <memory>
#include <string>

#include "prometheus/counter.h"
#include "prometheus/family.h"
#include "prometheus/gauge.h"
#include "prometheus/histogram.h"
#include "prometheus/registry.h"

namespace undriven {

class ServerMetrics {
 public:
  explicit ServerMetrics(prometheus::Registry* registry);

  prometheus::Gauge& SessionsActive(const std::string& mode) {
    return sessions_->Add({{"mode", mode}});
  }
  prometheus::Counter& Rejected(const std::string& reason) {
    return rejected_->Add({{"reason", reason}});
  }
  prometheus::Counter& Reloads(const std::string& model, const std::string& result) {
    return reloads_->Add({{"model", model}, {"result", result}});
  }
  prometheus::Gauge& ModelVersion(const std::string& model) {
    return version_->Add({{"model", model}});
  }

  prometheus::Counter& frames_generated() { return *frames_generated_; }
  prometheus::Counter& frames_late() { return *frames_late_; }
  prometheus::Counter& bytes_sent() { return *bytes_sent_; }
  prometheus::Gauge& streams_open() { return *streams_open_; }
  prometheus::Gauge& crowd_characters() { return *crowd_characters_; }
  prometheus::Counter& frames_reset() { return *frames_reset_; }
  prometheus::Counter& helper_frames() { return *helper_frames_; }
  prometheus::Gauge& fd_limit() { return *fd_limit_; }
  // Brings undriven_connections_refused_total up to `total` (the accept
  // guard's count). One caller thread.
  void SyncConnectionsRefused(uint64_t total) {
    if (total > refused_seen_) {
      connections_refused_->Increment(static_cast<double>(total - refused_seen_));
      refused_seen_ = total;
    }
  }
  prometheus::Histogram& lateness() { return *lateness_; }
  prometheus::Histogram& step_latency() { return *step_latency_; }
  prometheus::Histogram& batch_size() { return *batch_size_; }

 private:
  prometheus::Family<prometheus::Gauge>* sessions_;
  prometheus::Family<prometheus::Counter>* rejected_;
  prometheus::Family<prometheus::Counter>* reloads_;
  prometheus::Family<prometheus::Gauge>* version_;
  prometheus::Counter* frames_generated_;
  prometheus::Counter* frames_late_;
  prometheus::Counter* bytes_sent_;
  prometheus::Gauge* streams_open_;
  prometheus::Gauge* crowd_characters_;
  prometheus::Counter* frames_reset_;
  prometheus::Counter* helper_frames_;
  prometheus::Counter* connections_refused_;
  prometheus::Gauge* fd_limit_;
  uint64_t refused_seen_ = 0;
  prometheus::Histogram* lateness_;
  prometheus::Histogram* step_latency_;
  prometheus::Histogram* batch_size_;
};

}  // namespace undriven

#endif  // UNDRIVEN_SERVER_METRICS_H_
