// Subscribe to /edem/element_fractures with rcl (the C client library) and print each
// message and its records:
//
//   ros2 run destruction_sim_c_listener fracture_listener
//
//   FRACTURES frame=2 count=3 energy_J=0.4210
//     element=812 object=0 W_I=0.1403 r_max=0.00912 faces=14
//
// Ctrl-C (SIGINT) or SIGTERM stops it; it then prints "TOTAL messages=M fractures=N".
#include <signal.h>
#include <stdio.h>

#include <rcl/error_handling.h>
#include <rcl/rcl.h>
#include <rosidl_runtime_c/message_type_support_struct.h>

#include <destruction_sim_msgs/msg/element_fractures.h>

static volatile sig_atomic_t g_stop = 0;

static void on_signal(int sig)
{
  (void)sig;
  g_stop = 1;
}

// Print the failing call and rcl's reason, then leave main with status 1.
#define CHECK(call) \
  do { \
    rcl_ret_t rc_ = (call); \
    if (rc_ != RCL_RET_OK) { \
      fprintf(stderr, "fracture_listener: %s failed: %s\n", #call, rcl_get_error_string().str); \
      return 1; \
    } \
  } while (0)

static void print_fractures(const destruction_sim_msgs__msg__ElementFractures * msg)
{
  double energy = 0.0;
  for (size_t i = 0; i < msg->fracture_energies.size; ++i) {
    energy += msg->fracture_energies.data[i];
  }
  printf("FRACTURES frame=%llu count=%u energy_J=%.4f\n",
    (unsigned long long)msg->frame, (unsigned)msg->count, energy);
  // every array holds count entries (positions 3 per record); trust nothing beyond its size
  for (size_t i = 0; i < msg->count && i < msg->elements.size && i < msg->fracture_energies.size &&
    i < msg->object_ids.size && i < msg->r_max.size && i < msg->face_counts.size; ++i)
  {
    printf("  element=%u object=%u W_I=%.4f r_max=%.5f faces=%u\n",
      (unsigned)msg->elements.data[i], (unsigned)msg->object_ids.data[i],
      msg->fracture_energies.data[i], msg->r_max.data[i], (unsigned)msg->face_counts.data[i]);
  }
  fflush(stdout);
}

int main(int argc, char ** argv)
{
  rcl_allocator_t allocator = rcl_get_default_allocator();
  rcl_init_options_t init_options = rcl_get_zero_initialized_init_options();
  CHECK(rcl_init_options_init(&init_options, allocator));
  rcl_context_t context = rcl_get_zero_initialized_context();
  CHECK(rcl_init(argc, (const char * const *)argv, &init_options, &context));  // takes --ros-args

  rcl_node_t node = rcl_get_zero_initialized_node();
  rcl_node_options_t node_options = rcl_node_get_default_options();
  CHECK(rcl_node_init(&node, "fracture_listener", "", &context, &node_options));

  // The events are published reliable keep_all: a reliable keep_all reader gets all of them.
  rcl_subscription_options_t sub_options = rcl_subscription_get_default_options();
  sub_options.qos.history = RMW_QOS_POLICY_HISTORY_KEEP_ALL;
  sub_options.qos.reliability = RMW_QOS_POLICY_RELIABILITY_RELIABLE;
  const rosidl_message_type_support_t * type_support =
    ROSIDL_GET_MSG_TYPE_SUPPORT(destruction_sim_msgs, msg, ElementFractures);
  rcl_subscription_t sub = rcl_get_zero_initialized_subscription();
  CHECK(rcl_subscription_init(&sub, &node, type_support, "/edem/element_fractures", &sub_options));

  rcl_wait_set_t wait_set = rcl_get_zero_initialized_wait_set();
  CHECK(rcl_wait_set_init(&wait_set, 1, 0, 0, 0, 0, 0, &context, allocator));

  destruction_sim_msgs__msg__ElementFractures msg;
  if (!destruction_sim_msgs__msg__ElementFractures__init(&msg)) {
    fprintf(stderr, "fracture_listener: message init failed\n");
    return 1;
  }
  signal(SIGINT, on_signal);
  signal(SIGTERM, on_signal);
  printf("LISTENING /edem/element_fractures\n");
  fflush(stdout);

  unsigned long messages = 0, fractures = 0;
  while (!g_stop) {
    CHECK(rcl_wait_set_clear(&wait_set));
    CHECK(rcl_wait_set_add_subscription(&wait_set, &sub, NULL));
    rcl_ret_t rc = rcl_wait(&wait_set, RCL_MS_TO_NS(100));
    if (rc == RCL_RET_TIMEOUT) {
      continue;
    }
    if (rc != RCL_RET_OK) {
      if (g_stop) {
        break;       // a signal interrupted the wait
      }
      fprintf(stderr, "fracture_listener: rcl_wait failed: %s\n", rcl_get_error_string().str);
      return 1;
    }
    if (wait_set.subscriptions[0] == NULL) {
      continue;
    }
    rmw_message_info_t info;
    while (rcl_take(&sub, &msg, &info, NULL) == RCL_RET_OK) {
      print_fractures(&msg);
      messages += 1;
      fractures += msg.count;
    }
    rcl_reset_error();   // rcl_take's "nothing to take" leaves an error string set
  }
  printf("TOTAL messages=%lu fractures=%lu\n", messages, fractures);
  fflush(stdout);

  destruction_sim_msgs__msg__ElementFractures__fini(&msg);
  CHECK(rcl_wait_set_fini(&wait_set));
  CHECK(rcl_subscription_fini(&sub, &node));
  CHECK(rcl_node_fini(&node));
  CHECK(rcl_shutdown(&context));
  CHECK(rcl_context_fini(&context));
  CHECK(rcl_init_options_fini(&init_options));
  return 0;
}
