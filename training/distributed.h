#pragma once
// Data-parallel training on CPU: N processes train one model over c10d's ProcessGroupGloo with a
// TCPStore (both in Debian's libtorch). Each rank draws a disjoint slice of every global batch,
// gradients are summed in buckets and divided by the world size, and rank 0 writes.
//
// Who is who comes from the environment a launcher sets: torchrun's RANK, WORLD_SIZE,
// MASTER_ADDR, MASTER_PORT; or Slurm's srun (SLURM_PROCID, SLURM_STEP_NUM_TASKS, the first host
// of the step's node list, a port derived from the job and step ids).

#include <torch/torch.h>

#include <cstdint>
#include <memory>
#include <string>
#include <vector>

namespace xvc::croco {

struct DistributedOptions {
  int rank = 0;
  int world_size = 1;
  std::string master_addr = "127.0.0.1";  // where rank 0's TCPStore listens
  int master_port = 29500;
  // The network interface Gloo binds to (GLOO_SOCKET_IFNAME). Empty: 127.0.0.1 when the master
  // is on this machine's loopback, else the address this machine's hostname resolves to.
  std::string interface;
  double timeout_seconds = 1800;    // a collective or the rendezvous waiting longer fails the run
  int64_t bucket_bytes = 25 << 20;  // gradients are all-reduced in flat buckets of about this size
  std::string source = "single process";  // which variables gave the ranks, for the log

  bool enabled() const { return world_size > 1; }
  std::string Check() const;
};

// Reads the launcher's variables (see the top of this file). Without any, a single process.
// Throws std::invalid_argument naming the variable when one is malformed or inconsistent.
DistributedOptions DistributedOptionsFromEnvironment();

// "node[03-05,9],login1" -> "node03"; "a,b" -> "a"; "gpu-1" -> "gpu-1" (Slurm's hostlist syntax).
std::string FirstHostOfNodeList(const std::string& node_list);

// A process group of world_size ranks (c10d ProcessGroupGloo over a TCPStore).
class ProcessGroup {
 public:
  explicit ProcessGroup(const DistributedOptions& options);
  ~ProcessGroup();
  ProcessGroup(const ProcessGroup&) = delete;
  ProcessGroup& operator=(const ProcessGroup&) = delete;

  int rank() const { return options_.rank; }
  int size() const { return options_.world_size; }

  // In place, blocking.
  void Broadcast(std::vector<torch::Tensor>* tensors, int root = 0);
  void AllReduceMax(std::vector<torch::Tensor>* tensors);
  void Barrier();
  // Every rank's `mine` (by rank), exchanged through the rendezvous store under `key`.
  std::vector<std::string> AllGather(const std::string& key, const std::string& mine);

  // Sums the gradients of `parameters` over the ranks and divides them by the world size, in
  // flat buckets of about options.bucket_bytes (the last parameters first, as backward produces
  // them), all buckets in flight at once; `extra` (float64, e.g. the step's loss) is summed in
  // the same round. Returns the seconds spent.
  double AverageGradients(const std::vector<torch::Tensor>& parameters, torch::Tensor* extra);

  // Fails (std::runtime_error) when the ranks' parameters are no longer bit-identical: each
  // rank's checksum of every parameter's bytes, compared over the group.
  void CheckReplicasIdentical(const std::vector<torch::Tensor>& parameters,
                              const std::string& when);

  // How many ranks of the group run on this machine (by hostname), for the threads each may use.
  int RanksOnThisHost();

  // True on every rank when `value` is the same on all of them.
  bool AllEqual(uint64_t value);

 private:
  struct Impl;
  DistributedOptions options_;
  std::unique_ptr<Impl> impl_;
};

}  // namespace xvc::croco
