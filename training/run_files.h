#pragma once
// What a training run keeps in its folder, shared by pre-training (trainer.h) and stereo / flow
// fine-tuning (finetune.h): numbered checkpoints written atomically (the model's parameters and
// buffers, the optimiser state, the step), resuming from the newest intact one, and the loss curve.

#include <torch/torch.h>

#include <exception>
#include <filesystem>
#include <memory>
#include <string>
#include <utility>
#include <vector>

namespace xvc::croco {

class ProcessGroup;
struct DistributedOptions;

// The start of a training run's process: the process group when `distributed` is enabled (log
// lines then name the rank; null otherwise), and LibTorch's threads: `threads`, or with 0 this
// machine's cores shared among the ranks on it, OpenBLAS's pool then as many.
std::unique_ptr<ProcessGroup> StartRunProcess(const DistributedOptions& distributed, int threads);

// AdamW over the model's parameters in two groups: weight decay on the matrices, none on biases
// and one-dimensional parameters (norms), as CroCo's param_groups_weight_decay. The learning rate
// is set per step by the caller.
std::unique_ptr<torch::optim::AdamW> MakeAdamW(torch::nn::Module& model, double beta1, double beta2,
                                               double weight_decay);

// "checkpoint-00000123.pt".
std::string CheckpointName(int64_t step);
// The run folder's checkpoints, oldest first.
std::vector<std::pair<int64_t, std::filesystem::path>> Checkpoints(
    const std::filesystem::path& dir);

// Writes <dir>/checkpoint-<step>.pt through a temporary and a rename, then keeps the newest `keep`.
void SaveCheckpoint(const std::filesystem::path& dir, int64_t step, int64_t samples,
                    torch::nn::Module& model, torch::optim::AdamW& optimizer, int keep);
// Loads a checkpoint into the model and optimiser; returns its step. Throws std::runtime_error
// naming the file when it is unreadable or lacks a parameter of the model (another preset).
int64_t LoadCheckpoint(const std::filesystem::path& path, torch::nn::Module& model,
                       torch::optim::AdamW& optimizer);
// The newest intact checkpoint of the folder loaded (a damaged one is set aside as
// <name>.damaged and the one before it used); 0 when there is none. Throws when every one is
// damaged.
int64_t ResumeFromNewestCheckpoint(const std::filesystem::path& dir, torch::nn::Module& model,
                                   torch::optim::AdamW& optimizer);
// A data-parallel run's start, after rank 0 prepared the run folder: `done_steps` is rank 0's
// resume step (or -1, with `setup_error` on rank 0, when it could not prepare it). Every rank gets
// the step; a fresh run takes rank 0's initial weights, a resumed one loads the same checkpoint on
// the other ranks; the replicas are then checked bit-identical. Returns the step; throws on every
// rank when rank 0 failed.
int64_t StartRanksTogether(ProcessGroup& group, int64_t done_steps,
                           const std::exception_ptr& setup_error, const std::filesystem::path& dir,
                           torch::nn::Module& model, torch::optim::AdamW& optimizer);
// Removes "checkpoint-*.pt.tmp.<pid>" files that a run killed while saving left behind.
void RemoveStaleCheckpointTemporaries(const std::filesystem::path& dir);

// A PNG of the loss against the step, titled with `what` ("masked loss").
void WriteLossCurve(const std::vector<std::pair<int64_t, double>>& losses, const std::string& path,
                    const std::string& what);

}  // namespace xvc::croco
