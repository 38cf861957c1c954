// xvc-infer: cross-view completion of one image pair with a trained model, written as a tensor file
// Python's torch.load reads and a completion figure, for number-for-number comparisons.
#include <spdlog/spdlog.h>

#include "stages/framework/stage.h"
#include "training/torch_runtime.h"
#include "training/trainer.h"

int main(int argc, char** argv) {
  xvc::EnsureThreadWaitEnvironment(argv);  // first: it may re-execute the program
  using namespace xvc;
  CLI::App app("Completes image 1 (masked) from image 2 with a CroCo v2 model.", "infer");
  croco::InferOptions options;
  std::string log_level = "info";
  app.add_option("--preset", options.preset,
                 "tiny, mini, vitb_small, vitb_base, vitl_base or croco_v1");
  app.add_option("--weights", options.weights,
                 "State dict (xvc-train's export or a re-saved CroCo checkpoint)")
      ->required();
  app.add_option("--image1", options.image1, "The image to complete (centre 224x224 used)")
      ->required();
  app.add_option("--image2", options.image2, "The reference view")->required();
  app.add_option("--mask", options.mask_file,
                 "Text file of masked token indices (0-195, row-major)");
  app.add_option("--mask-seed", options.mask_seed, "Without --mask: seed of a random mask");
  app.add_option("--out", options.out_dir, "Output folder: prediction.pt, completion.png")
      ->required();
  app.add_option("--log-level", log_level, "trace, debug, info, warn, error or off");
  const StageHelp help{{"xvc-infer --weights out/train/croco-tiny-state_dict.pt --image1 a_1.jpg "
                        "--image2 a_2.jpg --out out/completion"},
                       false};
  return StageMain(&app, argc, argv, help, [&] {
    SetUpLogging(log_level);
    const croco::InferResult r = croco::InferCompletion(options);
    SPDLOG_INFO("xvc-infer: {} tokens masked, masked loss {:.4f}; wrote {} and {}", r.masked,
                r.loss, r.tensor_path, r.figure_path);
    return kExitOk;
  });
}
