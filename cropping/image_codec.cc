#include "cropping/image_codec.h"

#include <png.h>

#include <csetjmp>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <stdexcept>
#include <vector>

// jpeglib.h needs <cstdio> before it.
#include <jerror.h>
#include <jpeglib.h>

#include "geometry/error.h"

namespace xvc {
namespace {

// No decoded image may take more than this (8-bit BGR): a header claiming more is an error rather
// than an allocation that takes the machine's memory.
constexpr size_t kMaxDecodedBytes = size_t(3) << 30;

// ---- JPEG ----------------------------------------------------------------------------------

struct JpegErrorManager {
  jpeg_error_mgr base;
  std::jmp_buf jump;
  char message[JMSG_LENGTH_MAX] = {0};
  char warning[JMSG_LENGTH_MAX] = {0};
  bool data_ended_early = false;
};

void JpegErrorExit(j_common_ptr info) {
  auto* manager = reinterpret_cast<JpegErrorManager*>(info->err);
  (*info->err->format_message)(info, manager->message);
  std::longjmp(manager->jump, 1);
}

// Keeps the first warning instead of printing it; notes when the data ended before the image did
// (libjpeg then fills the rest with grey).
void JpegEmitMessage(j_common_ptr info, int level) {
  if (level >= 0) return;  // trace output
  auto* manager = reinterpret_cast<JpegErrorManager*>(info->err);
  ++info->err->num_warnings;
  if (info->err->msg_code == JWRN_JPEG_EOF || info->err->msg_code == JWRN_HIT_MARKER) {
    if (!manager->data_ended_early) (*info->err->format_message)(info, manager->message);
    manager->data_ended_early = true;
  }
  if (manager->warning[0] == 0) (*info->err->format_message)(info, manager->warning);
}

// Everything the decoder writes lives here, outside the function that calls setjmp.
struct JpegDecode {
  JpegErrorManager manager;
  cv::Mat bgr;
  cv::Mat cmyk;
  int full_width = 0, full_height = 0;
};

// Adobe's inverted CMYK (what Photoshop writes, and what cv::imdecode assumes) to BGR.
void CmykToBgr(const cv::Mat& cmyk, cv::Mat* bgr) {
  for (int y = 0; y < cmyk.rows; ++y) {
    const uchar* in = cmyk.ptr<uchar>(y);
    uchar* out = bgr->ptr<uchar>(y);
    for (int x = 0; x < cmyk.cols; ++x, in += 4, out += 3) {
      const int k = in[3];
      out[2] = static_cast<uchar>(k - (((255 - in[0]) * k) >> 8));
      out[1] = static_cast<uchar>(k - (((255 - in[1]) * k) >> 8));
      out[0] = static_cast<uchar>(k - (((255 - in[2]) * k) >> 8));
    }
  }
}

bool DecodeJpeg(const std::string& data, int scale, JpegDecode* state) {
  jpeg_decompress_struct info;
  info.err = jpeg_std_error(&state->manager.base);
  state->manager.base.error_exit = JpegErrorExit;
  state->manager.base.emit_message = JpegEmitMessage;
  if (setjmp(state->manager.jump)) {
    jpeg_destroy_decompress(&info);
    return false;
  }
  jpeg_create_decompress(&info);
  jpeg_mem_src(&info, reinterpret_cast<const unsigned char*>(data.data()),
               static_cast<unsigned long>(data.size()));
  jpeg_read_header(&info, TRUE);
  state->full_width = static_cast<int>(info.image_width);
  state->full_height = static_cast<int>(info.image_height);
  info.scale_num = 1;
  info.scale_denom = static_cast<unsigned int>(scale);
  const bool cmyk = info.jpeg_color_space == JCS_CMYK || info.jpeg_color_space == JCS_YCCK;
  info.out_color_space = cmyk ? JCS_CMYK : JCS_EXT_BGR;  // greyscale is replicated by libjpeg
  jpeg_calc_output_dimensions(&info);
  if (size_t(info.output_width) * info.output_height * 4 > kMaxDecodedBytes) {
    std::snprintf(state->manager.message, sizeof(state->manager.message),
                  "%ux%u pixels is too large to decode", info.image_width, info.image_height);
    jpeg_destroy_decompress(&info);
    return false;
  }
  jpeg_start_decompress(&info);
  cv::Mat* rows = cmyk ? &state->cmyk : &state->bgr;
  rows->create(static_cast<int>(info.output_height), static_cast<int>(info.output_width),
               cmyk ? CV_8UC4 : CV_8UC3);
  while (info.output_scanline < info.output_height) {
    JSAMPROW row = rows->ptr<uchar>(static_cast<int>(info.output_scanline));
    jpeg_read_scanlines(&info, &row, 1);
  }
  jpeg_finish_decompress(&info);
  jpeg_destroy_decompress(&info);
  if (cmyk) {
    state->bgr.create(state->cmyk.size(), CV_8UC3);
    CmykToBgr(state->cmyk, &state->bgr);
  }
  return !state->manager.data_ended_early;
}

// ---- PNG -----------------------------------------------------------------------------------

struct PngDecode {
  const std::string* data = nullptr;
  size_t at = 0;
  char message[256] = {0};
  char warning[256] = {0};
  cv::Mat bgr;
  std::vector<png_bytep> rows;
  int width = 0, height = 0;
};

void PngError(png_structp png, png_const_charp message) {
  auto* state = static_cast<PngDecode*>(png_get_error_ptr(png));
  std::snprintf(state->message, sizeof(state->message), "%s", message);
  png_longjmp(png, 1);
}

void PngWarning(png_structp png, png_const_charp message) {
  auto* state = static_cast<PngDecode*>(png_get_error_ptr(png));
  if (state->warning[0] == 0) std::snprintf(state->warning, sizeof(state->warning), "%s", message);
}

void PngRead(png_structp png, png_bytep out, png_size_t count) {
  auto* state = static_cast<PngDecode*>(png_get_io_ptr(png));
  if (count > state->data->size() - state->at) png_error(png, "the file ends early (truncated)");
  std::memcpy(out, state->data->data() + state->at, count);
  state->at += count;
}

bool DecodePng(PngDecode* state) {
  png_structp png = png_create_read_struct(PNG_LIBPNG_VER_STRING, state, PngError, PngWarning);
  if (png == nullptr) {
    std::snprintf(state->message, sizeof(state->message), "libpng could not start");
    return false;
  }
  png_infop info = png_create_info_struct(png);
  if (info == nullptr) {
    png_destroy_read_struct(&png, nullptr, nullptr);
    std::snprintf(state->message, sizeof(state->message), "libpng could not start");
    return false;
  }
  if (setjmp(png_jmpbuf(png))) {
    png_destroy_read_struct(&png, &info, nullptr);
    return false;
  }
  png_set_read_fn(png, state, PngRead);
  png_read_info(png, info);
  png_uint_32 width = 0, height = 0;
  int bit_depth = 0, color_type = 0;
  png_get_IHDR(png, info, &width, &height, &bit_depth, &color_type, nullptr, nullptr, nullptr);
  if (size_t(width) * height * 3 > kMaxDecodedBytes)
    png_error(png, "the image is too large to decode");
  // cv::imdecode's IMREAD_COLOR conversions, in its order.
  if (bit_depth == 16) png_set_strip_16(png);
  png_set_strip_alpha(png);
  if (color_type == PNG_COLOR_TYPE_PALETTE) png_set_palette_to_rgb(png);
  if ((color_type & PNG_COLOR_MASK_COLOR) == 0 && bit_depth < 8)
    png_set_expand_gray_1_2_4_to_8(png);
  if ((color_type & PNG_COLOR_MASK_COLOR) != 0)
    png_set_bgr(png);
  else
    png_set_gray_to_rgb(png);
  png_set_interlace_handling(png);
  png_read_update_info(png, info);
  if (png_get_rowbytes(png, info) != size_t(width) * 3)
    png_error(png, "unexpected row layout after conversion to BGR");
  state->width = static_cast<int>(width);
  state->height = static_cast<int>(height);
  state->bgr.create(state->height, state->width, CV_8UC3);
  state->rows.resize(height);
  for (png_uint_32 y = 0; y < height; ++y) state->rows[y] = state->bgr.ptr<uchar>(int(y));
  png_read_image(png, state->rows.data());
  png_read_end(png, nullptr);
  png_destroy_read_struct(&png, &info, nullptr);
  return true;
}

// ---- JPEG encoding ---------------------------------------------------------------------------

// libjpeg-turbo straight from OpenCV's BGR rows (no colour conversion copy), into memory.
// Returns false with `error` set on failure. Only plain data lives across the setjmp.
bool EncodeBgrJpeg(const cv::Mat& image, int quality, unsigned char** data, unsigned long* size,
                   JpegErrorManager* manager) {
  jpeg_compress_struct info;
  info.err = jpeg_std_error(&manager->base);
  manager->base.error_exit = JpegErrorExit;
  if (setjmp(manager->jump)) {
    jpeg_destroy_compress(&info);
    return false;
  }
  jpeg_create_compress(&info);
  jpeg_mem_dest(&info, data, size);
  info.image_width = static_cast<JDIMENSION>(image.cols);
  info.image_height = static_cast<JDIMENSION>(image.rows);
  info.input_components = 3;
  info.in_color_space = JCS_EXT_BGR;
  jpeg_set_defaults(&info);  // 4:2:0 chroma, as OpenCV's and PIL's encoders by default
  jpeg_set_quality(&info, quality, TRUE);
  jpeg_start_compress(&info, TRUE);
  while (info.next_scanline < info.image_height) {
    JSAMPROW row = const_cast<JSAMPROW>(image.ptr<uchar>(static_cast<int>(info.next_scanline)));
    jpeg_write_scanlines(&info, &row, 1);
  }
  jpeg_finish_compress(&info);
  jpeg_destroy_compress(&info);
  return true;
}

}  // namespace

ImageFormat SniffImageFormat(const std::string& data) {
  const auto byte = [&](size_t k) { return static_cast<unsigned char>(data[k]); };
  if (data.size() > 3 && byte(0) == 0xFF && byte(1) == 0xD8 && byte(2) == 0xFF)
    return ImageFormat::kJpeg;
  if (data.size() > 8 && std::memcmp(data.data(), "\x89PNG\r\n\x1a\n", 8) == 0)
    return ImageFormat::kPng;
  return ImageFormat::kOther;
}

DecodedImage DecodeImageBgr(const std::string& data, int scale) {
  XVC_CHECK(scale == 1 || scale == 2 || scale == 4 || scale == 8,
            "decode scale must be 1, 2, 4 or 8");
  DecodedImage result;
  switch (SniffImageFormat(data)) {
    case ImageFormat::kJpeg: {
      JpegDecode state;
      const bool ok = DecodeJpeg(data, scale, &state);
      result.full_width = state.full_width;
      result.full_height = state.full_height;
      result.warning = state.manager.warning;
      if (!ok) {
        result.error =
            std::string("JPEG: ") + state.manager.message +
            (state.manager.data_ended_early ? " (the file is truncated or damaged)" : "");
        return result;
      }
      result.bgr = std::move(state.bgr);
      result.scale = scale;
      return result;
    }
    case ImageFormat::kPng: {
      PngDecode state;
      state.data = &data;
      const bool ok = DecodePng(&state);
      result.warning = state.warning;
      if (!ok) {
        result.error = std::string("PNG: ") + state.message;
        return result;
      }
      result.bgr = std::move(state.bgr);
      result.full_width = state.width;
      result.full_height = state.height;
      return result;
    }
    case ImageFormat::kOther:
      break;
  }
  result.error = "neither a JPEG nor a PNG";
  return result;
}

std::string EncodeJpeg(const cv::Mat& image, int quality) {
  XVC_CHECK(quality >= 1 && quality <= 100, "JPEG quality must be in 1-100");
  XVC_CHECK(!image.empty() && image.depth() == CV_8U && image.channels() == 3,
            "EncodeJpeg takes 8-bit BGR images");
  unsigned char* data = nullptr;
  unsigned long size = 0;
  JpegErrorManager manager;
  const bool ok = EncodeBgrJpeg(image, quality, &data, &size, &manager);
  std::string bytes = ok ? std::string(reinterpret_cast<const char*>(data), size) : std::string();
  std::free(data);
  if (!ok) throw std::runtime_error(std::string("JPEG encoding failed: ") + manager.message);
  return bytes;
}

}  // namespace xvc
