#include "training/distributed.h"

#include <spdlog/spdlog.h>
#include <unistd.h>

#include <chrono>
#include <cstdlib>
#include <optional>
#include <sstream>
#include <stdexcept>
#include <torch/csrc/distributed/c10d/ProcessGroupGloo.hpp>
#include <torch/csrc/distributed/c10d/TCPStore.hpp>

#include "geometry/error.h"

namespace xvc::croco {
namespace {

std::optional<std::string> Variable(const char* name) {
  const char* value = std::getenv(name);
  if (value == nullptr || *value == '\0') return std::nullopt;
  return std::string(value);
}

int64_t IntegerVariable(const char* name, const std::string& text, int64_t lo, int64_t hi) {
  size_t used = 0;
  int64_t value = 0;
  try {
    value = std::stoll(text, &used);
  } catch (const std::exception&) {
    used = 0;
  }
  if (used != text.size() || text.empty() || value < lo || value > hi)
    throw std::invalid_argument(std::string(name) + "='" + text + "' is not an integer in [" +
                                std::to_string(lo) + ", " + std::to_string(hi) + "]");
  return value;
}

std::chrono::milliseconds Milliseconds(double seconds) {
  return std::chrono::milliseconds(static_cast<int64_t>(seconds * 1000));
}

bool IsLoopback(const std::string& host) {
  return host == "localhost" || host.rfind("127.", 0) == 0 || host == "::1";
}

}  // namespace

std::string DistributedOptions::Check() const {
  std::ostringstream problem;
  if (world_size < 1) problem << "world size must be >= 1; ";
  if (rank < 0 || rank >= world_size)
    problem << "rank " << rank << " is outside [0, " << world_size << "); ";
  if (world_size > 1 && master_addr.empty()) problem << "the master address is empty; ";
  if (master_port < 1 || master_port > 65535) problem << "master port must be in [1, 65535]; ";
  if (!(timeout_seconds > 0)) problem << "the timeout must be > 0 s; ";
  if (bucket_bytes < 1024) problem << "buckets must hold at least 1024 bytes; ";
  return JoinedProblems(problem);
}

std::string FirstHostOfNodeList(const std::string& node_list) {
  // The first entry ends at a comma outside brackets.
  size_t end = 0;
  int depth = 0;
  for (; end < node_list.size(); ++end) {
    if (node_list[end] == '[') ++depth;
    if (node_list[end] == ']') --depth;
    if (node_list[end] == ',' && depth == 0) break;
  }
  const std::string first = node_list.substr(0, end);
  const size_t open = first.find('[');
  if (open == std::string::npos) return first;
  const size_t close = first.find(']', open);
  if (close == std::string::npos)
    throw std::invalid_argument("node list '" + node_list + "' has an unclosed '['");
  // The range's first number, with its zero padding: "03-05,9" -> "03".
  const std::string range = first.substr(open + 1, close - open - 1);
  const size_t stop = range.find_first_of(",-");
  return first.substr(0, open) + range.substr(0, stop) + first.substr(close + 1);
}

DistributedOptions DistributedOptionsFromEnvironment() {
  DistributedOptions options;
  const auto rank = Variable("RANK"), world = Variable("WORLD_SIZE");
  const auto slurm_rank = Variable("SLURM_PROCID"), slurm_tasks = Variable("SLURM_STEP_NUM_TASKS");
  if (rank || world) {
    if (!rank || !world)
      throw std::invalid_argument(std::string(rank ? "RANK" : "WORLD_SIZE") + " is set but " +
                                  (rank ? "WORLD_SIZE" : "RANK") + " is not");
    options.world_size = static_cast<int>(IntegerVariable("WORLD_SIZE", *world, 1, 1 << 20));
    options.rank = static_cast<int>(IntegerVariable("RANK", *rank, 0, options.world_size - 1));
    options.source = "RANK/WORLD_SIZE";
    if (options.world_size > 1) {
      const auto addr = Variable("MASTER_ADDR"), port = Variable("MASTER_PORT");
      if (!addr || !port)
        throw std::invalid_argument(
            "WORLD_SIZE=" + *world +
            " needs MASTER_ADDR and MASTER_PORT (where rank 0 listens); missing: " +
            (!addr ? std::string("MASTER_ADDR ") : std::string()) +
            (!port ? std::string("MASTER_PORT") : std::string()));
      options.master_addr = *addr;
      options.master_port = static_cast<int>(IntegerVariable("MASTER_PORT", *port, 1, 65535));
    }
  } else if (slurm_rank && slurm_tasks) {
    // Inside an srun step (a batch script's own shell has SLURM_NTASKS but no step variables,
    // and stays one process).
    options.world_size =
        static_cast<int>(IntegerVariable("SLURM_STEP_NUM_TASKS", *slurm_tasks, 1, 1 << 20));
    options.rank =
        static_cast<int>(IntegerVariable("SLURM_PROCID", *slurm_rank, 0, options.world_size - 1));
    options.source = "Slurm (SLURM_PROCID/SLURM_STEP_NUM_TASKS)";
    if (const auto addr = Variable("MASTER_ADDR")) {
      options.master_addr = *addr;
    } else {
      const auto nodes = Variable("SLURM_STEP_NODELIST") ? Variable("SLURM_STEP_NODELIST")
                                                         : Variable("SLURM_JOB_NODELIST");
      if (!nodes && options.world_size > 1)
        throw std::invalid_argument(
            "under srun without MASTER_ADDR, SLURM_STEP_NODELIST or SLURM_JOB_NODELIST");
      if (nodes) options.master_addr = FirstHostOfNodeList(*nodes);
    }
    if (const auto port = Variable("MASTER_PORT")) {
      options.master_port = static_cast<int>(IntegerVariable("MASTER_PORT", *port, 1, 65535));
    } else {
      // A port of this job step, so that steps of one job and jobs sharing a node differ.
      const int64_t job = Variable("SLURM_JOB_ID")
                              ? IntegerVariable("SLURM_JOB_ID", *Variable("SLURM_JOB_ID"), 0,
                                                std::numeric_limits<int64_t>::max())
                              : 0;
      const int64_t step = Variable("SLURM_STEP_ID")
                               ? IntegerVariable("SLURM_STEP_ID", *Variable("SLURM_STEP_ID"), 0,
                                                 std::numeric_limits<int64_t>::max())
                               : 0;
      options.master_port = static_cast<int>(20000 + (job * 37 + step) % 30000);
    }
  }
  if (const auto name = Variable("GLOO_SOCKET_IFNAME")) options.interface = *name;
  return options;
}

struct ProcessGroup::Impl {
  c10::intrusive_ptr<c10d::TCPStore> store;
  c10::intrusive_ptr<c10d::ProcessGroupGloo> group;
  // Gradient buckets: parameter indices per bucket and a flat buffer each.
  std::vector<std::vector<size_t>> buckets;
  std::vector<torch::Tensor> flats;
  size_t parameter_count = 0;
};

namespace {

// An exception's message without the C++ backtrace c10::Error appends to what().
std::string MessageOf(const std::exception& error) {
  if (const auto* c10_error = dynamic_cast<const c10::Error*>(&error))
    return c10_error->what_without_backtrace();
  return error.what();
}

// Waits for `work`, turning a peer's death or a timeout into an error that says what happened.
template <typename Work>
void Wait(const Work& work, const DistributedOptions& options, const char* what) {
  try {
    work->wait();
  } catch (const std::exception& error) {
    throw std::runtime_error("rank " + std::to_string(options.rank) + " of " +
                             std::to_string(options.world_size) + ": " + what +
                             " failed (another rank stopped, or none answered within " +
                             std::to_string(static_cast<int64_t>(options.timeout_seconds)) +
                             " s): " + MessageOf(error).substr(0, 400));
  }
}

}  // namespace

ProcessGroup::ProcessGroup(const DistributedOptions& options)
    : options_(options), impl_(std::make_unique<Impl>()) {
  if (const std::string problem = options.Check(); !problem.empty())
    throw std::invalid_argument(problem);
  c10d::TCPStoreOptions store_options;
  store_options.port = static_cast<uint16_t>(options.master_port);
  store_options.isServer = options.rank == 0;
  store_options.numWorkers = static_cast<size_t>(options.world_size);
  store_options.waitWorkers = true;
  store_options.timeout = Milliseconds(options.timeout_seconds);
  const std::string where = options.master_addr + ":" + std::to_string(options.master_port);
  const auto store_start = std::chrono::steady_clock::now();
  try {
    impl_->store = c10::make_intrusive<c10d::TCPStore>(options.master_addr, store_options);
  } catch (const std::exception& error) {
    throw std::runtime_error("rank " + std::to_string(options.rank) + " of " +
                             std::to_string(options.world_size) + ": no rendezvous at " + where +
                             (options.rank == 0
                                  ? " (cannot listen there, or not every rank connected within "
                                  : " (rank 0 not reachable, or not every rank connected within ") +
                             std::to_string(static_cast<int64_t>(options.timeout_seconds)) +
                             " s): " + MessageOf(error).substr(0, 300));
  }
  // LibTorch 1.13's store (rank 0, the server) waits for every rank until they all joined or the
  // timeout passed, and then returns either way: Gloo would then wait as long again and fail
  // with a backtrace. Returning only at the timeout means not every rank came.
  if (options.rank == 0 && std::chrono::steady_clock::now() - store_start >=
                               std::chrono::duration<double>(options.timeout_seconds))
    throw std::runtime_error(
        "rank 0 of " + std::to_string(options.world_size) + ": no rendezvous at " + where +
        " (not every rank connected within " +
        std::to_string(static_cast<int64_t>(options.timeout_seconds)) +
        " s: are the other ranks started, with the same MASTER_ADDR and MASTER_PORT?)");
  auto group_options =
      c10d::ProcessGroupGloo::Options::create(Milliseconds(options.timeout_seconds));
  try {
    if (!options.interface.empty())
      group_options->devices.push_back(
          c10d::ProcessGroupGloo::createDeviceForInterface(options.interface));
    else if (IsLoopback(options.master_addr))
      group_options->devices.push_back(
          c10d::ProcessGroupGloo::createDeviceForHostname("127.0.0.1"));
    else
      group_options->devices.push_back(c10d::ProcessGroupGloo::createDefaultDevice());
    impl_->group = c10::make_intrusive<c10d::ProcessGroupGloo>(impl_->store, options.rank,
                                                               options.world_size, group_options);
  } catch (const std::exception& error) {
    throw std::runtime_error("rank " + std::to_string(options.rank) +
                             ": cannot set up Gloo (interface '" + options.interface +
                             "', master " + where + "): " + MessageOf(error).substr(0, 300));
  }
  SPDLOG_INFO("rank {} of {} joined ({}, rendezvous {})", options.rank, options.world_size,
              options.source, where);
}

ProcessGroup::~ProcessGroup() = default;

void ProcessGroup::Broadcast(std::vector<torch::Tensor>* tensors, int root) {
  c10d::BroadcastOptions opts;
  opts.rootRank = root;
  // Gloo broadcasts one tensor per call here (its CPU broadcast takes a single tensor).
  for (torch::Tensor& t : *tensors) {
    std::vector<at::Tensor> one{t};
    Wait(impl_->group->broadcast(one, opts), options_, "a broadcast");
  }
}

void ProcessGroup::AllReduceMax(std::vector<torch::Tensor>* tensors) {
  c10d::AllreduceOptions opts;
  opts.reduceOp = c10d::ReduceOp::MAX;
  for (torch::Tensor& t : *tensors) {
    std::vector<at::Tensor> one{t};
    Wait(impl_->group->allreduce(one, opts), options_, "an all-reduce");
  }
}

int ProcessGroup::RanksOnThisHost() {
  char name[256] = {};
  ::gethostname(name, sizeof(name) - 1);
  const std::string key = std::string("xvc/ranks-on/") + name;
  try {
    impl_->store->add(key, 1);
    Barrier();
    return static_cast<int>(impl_->store->add(key, 0));
  } catch (const c10::Error& error) {
    throw std::runtime_error("rank " + std::to_string(options_.rank) +
                             ": the rendezvous store failed: " + error.what_without_backtrace());
  }
}

void ProcessGroup::Barrier() { Wait(impl_->group->barrier(), options_, "a barrier"); }

std::vector<std::string> ProcessGroup::AllGather(const std::string& key, const std::string& mine) {
  std::vector<std::string> all(static_cast<size_t>(options_.world_size));
  try {
    impl_->store->set("xvc/" + key + "/" + std::to_string(options_.rank),
                      std::vector<uint8_t>(mine.begin(), mine.end()));
    for (int r = 0; r < options_.world_size; ++r) {
      const std::vector<uint8_t> value = impl_->store->get("xvc/" + key + "/" + std::to_string(r));
      all[static_cast<size_t>(r)].assign(value.begin(), value.end());
    }
  } catch (const c10::Error& error) {
    throw std::runtime_error(
        "rank " + std::to_string(options_.rank) + ": exchanging " + key +
        " through the rendezvous store failed: " + error.what_without_backtrace());
  }
  return all;
}

bool ProcessGroup::AllEqual(uint64_t value) {
  // Max of v and of -v over the ranks: equal everywhere when max(v) == -max(-v).
  const int64_t v = static_cast<int64_t>(value >> 2);
  std::vector<torch::Tensor> t{torch::tensor({v, -v}, torch::kInt64)};
  AllReduceMax(&t);
  return t[0][0].item<int64_t>() == -t[0][1].item<int64_t>();
}

double ProcessGroup::AverageGradients(const std::vector<torch::Tensor>& parameters,
                                      torch::Tensor* extra) {
  const auto start = std::chrono::steady_clock::now();
  torch::NoGradGuard no_grad;
  Impl& impl = *impl_;
  if (impl.parameter_count != parameters.size()) {
    // Buckets from the last parameter backwards, each up to bucket_bytes (one larger parameter
    // gets a bucket of its own).
    impl.buckets.clear();
    impl.flats.clear();
    int64_t bytes = 0;
    for (size_t k = parameters.size(); k-- > 0;) {
      const int64_t size = parameters[k].numel() * static_cast<int64_t>(sizeof(float));
      if (impl.buckets.empty() || bytes + size > options_.bucket_bytes) {
        impl.buckets.emplace_back();
        bytes = 0;
      }
      impl.buckets.back().push_back(k);
      bytes += size;
    }
    for (const auto& bucket : impl.buckets) {
      int64_t n = 0;
      for (size_t k : bucket) n += parameters[k].numel();
      impl.flats.push_back(torch::empty({n}, torch::kFloat32));
    }
    impl.parameter_count = parameters.size();
  }
  std::vector<std::vector<at::Tensor>> inputs;
  std::vector<c10::intrusive_ptr<c10d::Work>> works;
  for (size_t b = 0; b < impl.buckets.size(); ++b) {
    int64_t offset = 0;
    for (size_t k : impl.buckets[b]) {
      const torch::Tensor& p = parameters[k];
      torch::Tensor slice = impl.flats[b].narrow(0, offset, p.numel());
      if (p.grad().defined())
        slice.copy_(p.grad().reshape({-1}));
      else
        slice.zero_();
      offset += p.numel();
    }
    inputs.push_back({impl.flats[b]});
    works.push_back(impl.group->allreduce(inputs.back()));
  }
  if (extra != nullptr) {
    inputs.push_back({*extra});
    works.push_back(impl.group->allreduce(inputs.back()));
  }
  for (auto& work : works) Wait(work, options_, "the gradient all-reduce");
  const double scale = 1.0 / options_.world_size;
  for (size_t b = 0; b < impl.buckets.size(); ++b) {
    impl.flats[b].mul_(scale);
    int64_t offset = 0;
    for (size_t k : impl.buckets[b]) {
      torch::Tensor p = parameters[k];
      torch::Tensor slice = impl.flats[b].narrow(0, offset, p.numel()).view(p.sizes());
      if (p.grad().defined())
        p.mutable_grad().copy_(slice);
      else
        p.mutable_grad() = slice.clone();
      offset += p.numel();
    }
  }
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
}

void ProcessGroup::CheckReplicasIdentical(const std::vector<torch::Tensor>& parameters,
                                          const std::string& when) {
  // The int32 bit patterns of every float, summed in int64 (no widened copy) and mixed per
  // parameter: any changed bit of any element changes it.
  torch::NoGradGuard no_grad;
  uint64_t checksum = 0;
  for (size_t k = 0; k < parameters.size(); ++k) {
    const torch::Tensor bits = parameters[k].detach().contiguous().view(torch::kInt32);
    const uint64_t sum = static_cast<uint64_t>(bits.sum(torch::kInt64).item<int64_t>());
    checksum = checksum * 0x100000001B3ull ^ (sum + k);
  }
  if (!AllEqual(checksum))
    throw std::runtime_error("rank " + std::to_string(options_.rank) +
                             ": the ranks' parameters differ " + when +
                             " (replicas diverged; a rank ran other code or other data)");
}

}  // namespace xvc::croco
